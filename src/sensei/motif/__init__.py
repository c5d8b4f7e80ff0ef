"""VLM-Motif: distil annotator preferences into the semantic reward R_psi, relabel replays, plot r_sem."""

__all__ = ["RewardModel", "RewardNet", "load_reward_model", "save_reward_model"]


def __getattr__(name: str):  # imported on first use: the CLI's --help loads no torch
    if name in __all__:
        from sensei.motif import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
