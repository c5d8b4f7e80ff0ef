"""DreamerV3 + Plan2Explore agent core with SENSEI's exploration behaviours.

Public API (what the loop calls)::

    from sensei.agent import Agent
    agent = Agent(obs_space, act_space, cfg)      # gymnasium Dict obs space, Discrete/Box actions, Config
    agent.device                                  # torch.device from cfg.agent.device ("auto": cuda if available)
    agent.heads                                   # scalar heads of the world model, e.g. ("reward", "r_sem")
    state = agent.initial_state(num_envs)         # opaque policy state
    actions, state = agent.act(obs, is_first, state, mode="explore")   # or "task" / "eval"
        # obs["image"] uint8 (N, 64, 64, 3), obs["vector"] float32 (N, D); is_first bool (N,)
        # -> actions float32 (N, A): one-hot for Discrete, in-bounds floats for Box
    metrics = agent.train_step(batch)             # dict[str, float]; batch of (B, T) CPU tensors:
        # image uint8 (B,T,64,64,3), [vector float32 (B,T,D)], action float32 (B,T,A) taken BEFORE
        # each observation (zeros where is_first), reward float32 (B,T), is_first / is_terminal bool
        # (B,T), r_sem float32 (B,T) for sensei / motif / fixed, plus one key per cfg.agent.task_heads
    agent.checkpoint_state() -> dict; agent.load_checkpoint_state(d)

Helpers for tests and analysis: ``agent.world_model.loss(batch)`` (total, parts, posterior
states), ``agent.disagreement(h, z, a)`` (r_dis), ``agent.imagine`` / ``agent.imagined_rewards``.

Modules: ``distributions`` (symlog, twohot, unimix categoricals), ``nets`` (MLP, GRU, CNNs),
``world_model`` (RSSM, heads, KL balancing), ``ensemble`` (Plan2Explore), ``actor_critic``
(lambda-returns, return normalisation, per-source critics), ``behaviors`` (reward sources and
the Go-Explore switch), ``agent`` (the Agent).
"""

from sensei.agent.agent import Agent

__all__ = ["Agent"]
