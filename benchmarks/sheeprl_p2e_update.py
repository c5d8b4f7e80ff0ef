"""Time one update of sheeprl's p2e_dv3 exploration agent on random data (runs in the sheeprl venv).

One update is what sheeprl's exploration loop does per gradient step: the slow-critic copies, then
``sheeprl.algos.p2e_dv3.p2e_dv3_exploration.train`` (world model, 8-member ensemble, exploration
actor and its critics, task actor-critic). The sizes are set explicitly because sheeprl's p2e config
defaults to the XL model, and the thread count is set with ``torch.set_num_threads`` because the
config's ``num_threads`` no longer has an effect once torch is imported.

    /work/sheeprl-venv/bin/python benchmarks/sheeprl_p2e_update.py --size tiny --threads 2 --warmup 1 --iters 3

Prints one JSON line: {"impl": "sheeprl", "size": ..., "sec_per_update": ..., "peak_rss_gb": ...,
"gflop_per_update": ..., ...}.
This file only imports sheeprl; it is not part of the sensei package.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import torch

# Matched to sensei.config.SIZES: deter = recurrent state, units = dense units and the hidden size of
# the prior and posterior, cnn_depth = cnn channels multiplier.
SIZES = {
    "debug": dict(deter=64, units=64, layers=1, cnn_depth=8),
    "tiny": dict(deter=256, units=256, layers=2, cnn_depth=16),
    "S": dict(deter=512, units=512, layers=2, cnn_depth=32),
    "M": dict(deter=1024, units=640, layers=3, cnn_depth=48),
    "L": dict(deter=2048, units=768, layers=4, cnn_depth=64),
}
PRECISIONS = {"fp32": "32-true", "bf16": "bf16-mixed"}


def compose_config(size: str, batch_size: int, batch_length: int, ensemble_size: int, precision: str):
    """sheeprl's resolved config for exp=p2e_dv3_exploration at our matched sizes (a sheeprl dotdict)."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf
    from sheeprl.cli import check_configs
    from sheeprl.utils.utils import dotdict

    dims = SIZES[size]
    overrides = [
        "exp=p2e_dv3_exploration",
        "env=dummy",
        "env.num_envs=1",
        "algo.cnn_keys.encoder=[rgb]",
        "algo.mlp_keys.encoder=[]",
        f"algo.per_rank_batch_size={batch_size}",
        f"algo.per_rank_sequence_length={batch_length}",
        f"algo.dense_units={dims['units']}",
        f"algo.mlp_layers={dims['layers']}",
        f"algo.world_model.encoder.cnn_channels_multiplier={dims['cnn_depth']}",
        f"algo.world_model.recurrent_model.recurrent_state_size={dims['deter']}",
        f"algo.world_model.transition_model.hidden_size={dims['units']}",
        f"algo.world_model.representation_model.hidden_size={dims['units']}",
        "algo.world_model.stochastic_size=32",
        "algo.world_model.discrete_size=32",
        f"algo.ensembles.n={ensemble_size}",
        "algo.compile.enabled=False",
        "algo.run_test=False",
        "fabric.accelerator=cpu",
        "fabric.devices=1",
        "fabric.strategy=auto",
        f"fabric.precision={PRECISIONS[precision]}",
        # Our train_step's metrics are a few scalars; sheeprl's aggregator would add entropy terms.
        "metric.log_level=0",
        "model_manager.disabled=True",
        "checkpoint.save_last=False",
    ]
    with initialize_config_module(config_module="sheeprl.configs", version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    cfg = dotdict(OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True))
    check_configs(cfg)
    return cfg


def random_batch(batch_size: int, batch_length: int, num_actions: int) -> dict[str, torch.Tensor]:
    """A batch as sheeprl's replay gives it to train(): float tensors shaped (T, B, ...)."""
    T, B = batch_length, batch_size
    actions = torch.nn.functional.one_hot(torch.randint(num_actions, (T, B)), num_actions).float()  # (T, B, A)
    is_first = torch.zeros(T, B, 1)
    is_first[0] = 1.0
    return {
        "rgb": torch.randint(0, 256, (T, B, 3, 64, 64), dtype=torch.uint8).float(),  # channels first, 0..255
        "actions": actions,
        "rewards": torch.randn(T, B, 1),
        "terminated": torch.zeros(T, B, 1),
        "truncated": torch.zeros(T, B, 1),
        "is_first": is_first,
    }


def run(fabric, cfg, args) -> dict:
    """Build sheeprl's agent and optimizers as its exploration main() does, then time updates."""
    import gymnasium as gym
    import hydra
    import numpy as np
    from sheeprl.algos.dreamer_v3.utils import Moments
    from sheeprl.algos.p2e_dv3.agent import build_agent
    from sheeprl.algos.p2e_dv3.p2e_dv3_exploration import train
    from sheeprl.utils.metric import MetricAggregator

    MetricAggregator.disabled = True
    obs_space = gym.spaces.Dict({"rgb": gym.spaces.Box(0, 255, (3, 64, 64), np.uint8)})
    actions_dim = (args.actions,)
    world_model, ensembles, actor_task, critic_task, target_critic_task, actor_expl, critics_expl, _ = build_agent(
        fabric, actions_dim, False, cfg, obs_space
    )

    def adam(opt_cfg, module):
        return hydra.utils.instantiate(opt_cfg, params=module.parameters(), _convert_="all")

    world_opt, actor_task_opt, critic_task_opt, ensemble_opt, actor_expl_opt = fabric.setup_optimizers(
        adam(cfg.algo.world_model.optimizer, world_model),
        adam(cfg.algo.actor.optimizer, actor_task),
        adam(cfg.algo.critic.optimizer, critic_task),
        adam(cfg.algo.ensembles.optimizer, ensembles),
        adam(cfg.algo.actor.optimizer, actor_expl),
    )
    for critic in critics_expl.values():
        critic["optimizer"] = fabric.setup_optimizers(adam(cfg.algo.critic.optimizer, critic["module"]))
    moments_cfg = cfg.algo.actor.moments
    new_moments = lambda: Moments(  # noqa: E731
        moments_cfg.decay, moments_cfg.max, moments_cfg.percentile.low, moments_cfg.percentile.high
    )
    moments_expl = {k: new_moments() for k in critics_expl}
    moments_task = new_moments()
    tau = cfg.algo.critic.tau
    batch = random_batch(args.batch_size, args.batch_length, args.actions)

    def update() -> None:
        for online, target in [(critic_task.module, target_critic_task)] + [
            (c["module"].module, c["target_module"]) for c in critics_expl.values()
        ]:
            for p, tp in zip(online.parameters(), target.parameters()):
                tp.data.copy_(tau * p.data + (1 - tau) * tp.data)
        train(
            fabric, world_model, actor_task, critic_task, target_critic_task, world_opt, actor_task_opt,
            critic_task_opt, {k: v.clone() for k, v in batch.items()}, None, cfg,
            ensembles=ensembles, ensemble_optimizer=ensemble_opt, actor_exploration=actor_expl,
            critics_exploration=critics_expl, actor_exploration_optimizer=actor_expl_opt,
            moments_exploration=moments_expl, moments_task=moments_task, is_continuous=False,
            actions_dim=actions_dim,
        )

    gflop, remaining_warmup = None, args.warmup
    if args.flops:  # the counted update doubles as the first warm-up update
        from torch.utils.flop_counter import FlopCounterMode

        counter = FlopCounterMode(display=False)
        with counter:
            update()
        gflop, remaining_warmup = counter.get_total_flops() / 1e9, max(args.warmup - 1, 0)
    for _ in range(remaining_warmup):
        update()
    start, start_cpu = time.perf_counter(), time.process_time()
    for _ in range(args.iters):
        update()
    elapsed, elapsed_cpu = time.perf_counter() - start, time.process_time() - start_cpu
    params = sum(
        p.numel()
        for m in [world_model, ensembles, actor_task, critic_task, actor_expl]
        + [c["module"] for c in critics_expl.values()]
        for p in m.parameters()
    )
    return {
        "impl": "sheeprl",
        "size": args.size,
        "precision": args.precision,
        "threads": torch.get_num_threads(),
        "batch_size": args.batch_size,
        "batch_length": args.batch_length,
        "ensemble_size": args.ensemble_size,
        "iters": args.iters,
        # CPU seconds summed over threads: less sensitive than wall time to other processes' load.
        "cpu_sec_per_update": elapsed_cpu / args.iters,
        "sec_per_update": elapsed / args.iters,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,  # ru_maxrss is in KiB
        "params": params,
        "gflop_per_update": gflop,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=list(SIZES), default="tiny")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--iters", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--batch-length", type=int, default=64)
    parser.add_argument("--ensemble-size", type=int, default=8)
    parser.add_argument("--actions", type=int, default=7, help="size of the Discrete action space")
    parser.add_argument("--precision", choices=list(PRECISIONS), default="fp32")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--flops", action=argparse.BooleanOptionalAction, default=True,
                        help="count the GFLOP of one update (FlopCounterMode) on the first warm-up update")
    args = parser.parse_args(argv)
    if args.iters < 1:
        parser.error("--iters must be >= 1")

    torch.set_num_threads(args.threads)
    from lightning.fabric import Fabric

    cfg = compose_config(args.size, args.batch_size, args.batch_length, args.ensemble_size, args.precision)
    cfg.seed = args.seed
    # What sheeprl's run_algorithm() sets up before it starts an algorithm.
    torch.set_float32_matmul_precision(cfg.float32_matmul_precision)
    torch.distributions.Distribution.set_default_validate_args(cfg.distribution.validate_args)
    fabric = Fabric(accelerator="cpu", devices=1, strategy="auto", precision=cfg.fabric.precision)
    fabric.seed_everything(args.seed)
    result = fabric.launch(run, cfg, args)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
