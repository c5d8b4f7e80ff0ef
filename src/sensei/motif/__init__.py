"""VLM-Motif: distil annotator preferences into the semantic reward R_psi, relabel replays, plot r_sem."""

from sensei.lazy import lazy_getattr

__all__ = ["RewardModel", "RewardNet", "load_reward_model", "save_reward_model"]

# Imported on first use: the CLI's --help loads no torch.
__getattr__ = lazy_getattr(__name__, dict.fromkeys(__all__, "sensei.motif.model"))
