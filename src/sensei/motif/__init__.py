"""VLM-Motif: distil annotator preferences into the semantic reward R_psi, relabel replays, plot r_sem."""

from sensei.motif.model import RewardModel, RewardNet, load_reward_model, save_reward_model

__all__ = ["RewardModel", "RewardNet", "load_reward_model", "save_reward_model"]
