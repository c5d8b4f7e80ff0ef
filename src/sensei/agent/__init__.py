"""DreamerV3 + Plan2Explore agent core with SENSEI's exploration behaviours.

Public API (what the loop calls)::

    from sensei.agent import Agent
    agent = Agent(obs_space, act_space, cfg)      # gymnasium Dict obs space, Discrete/Box actions, Config
    agent.device                                  # torch.device from cfg.agent.device ("auto": cuda if available)
    agent.heads                                   # scalar heads of the world model, e.g. ("reward", "r_sem")
    state = agent.initial_state(num_envs)         # opaque policy state
    actions, state = agent.act(obs, is_first, state, mode="explore")   # or "task" / "eval"
        # obs["image"] uint8 (N, 64, 64, 3), obs["vector"] float32 (N, D); is_first bool (N,)
        # -> actions float32 (N, A), the policy's normalised actions: one-hot for Discrete, [-1, 1]
        #    for Box (sensei.envs.codec.ActionCodec converts them to env units; the replay stores them as is)
    metrics = agent.train_step(batch)             # dict[str, float]; batch of (B, T) CPU tensors:
        # image uint8 (B,T,64,64,3), [vector float32 (B,T,D)], action float32 (B,T,A) taken BEFORE
        # each observation (zeros where is_first), reward float32 (B,T), is_first / is_terminal bool
        # (B,T), r_sem float32 (B,T) for behaviours that need R_psi, plus one key per cfg.agent.task_heads
    agent.save(path); agent = Agent.load(path)     # one file: config, spaces, weights, optimisers
    agent.checkpoint_state() -> dict; agent.load_checkpoint_state(d)   # the same state, for the loop's checkpoint

Helpers for tests and analysis: ``agent.world_model.loss(batch)`` (total, parts, posterior
states), ``agent.world_model.imagine(actor, start, backprop)`` (an imagined trajectory) and
``behaviors.imagined_rewards(sources, world_model, ensemble, traj)`` (its rewards per source).

Modules: ``distributions`` (symlog, twohot, unimix categoricals), ``nets`` (MLP, GRU, CNNs),
``optim`` (Adam with gradient clipping), ``world_model`` (RSSM, heads, KL balancing, imagination),
``ensemble`` (Plan2Explore), ``actor_critic`` (lambda-returns, return normalisation, per-source
critics), ``behaviors`` (the behaviour table, reward sources, the Go-Explore switch), ``agent``
(the Agent).
"""

from sensei.agent.agent import Agent

__all__ = ["Agent"]
