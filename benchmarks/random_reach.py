"""What uniform random acting reaches in an env: episodes with each interaction per 1000 env steps.

Issue 32 asks whether ``random`` (and Plan2Explore) ever open KeyRoom-S15's door at the evidence preset's
64.5K steps per run; a ``random`` trial acts uniformly at random (its world model never acts), so its
interactions are those of this loop, at a fraction of the cost (no model, no replay). Each seed is one
``make_env(seed=...)`` run for ``--steps`` env steps, episodes counted as they end (as in a run's
``episodes.jsonl``).

With ``--motif DIR`` (one R_psi folder per seed) it also scores every frame it visits, reset frames included,
with that seed's R_psi and prints their mean per step standardised by the R_psi's training-set statistics: the
``r_psi.mean_standardized`` of a ``random`` trial's summary, the number gate c compares (issue 31), without the
trial's world model. The env and action seeds are not a trial's, so it is the same acting, not the same steps.

    python benchmarks/random_reach.py minihack:KeyRoom-S15 --steps 64500 --seeds 0 1 2
    python benchmarks/random_reach.py minihack:KeyChest --seeds 0 --motif SHARED-s0/motif
    python benchmarks/random_reach.py minihack:KeyChest --seeds 0 1 --probs .25 .2 .15 .2 .2   # a drift north

With ``--probs`` every step draws its action from those probabilities instead of uniformly (a fixed bias, the
same in every state): how much a policy that is near uniform by its entropy, but not exactly, loses by drifting.

Two reference policies for gate c (issue 31: does pure Motif fetch the key more often than uniform acting?), MiniHack
only:

- ``--seek``: a perfect follower of the oracle's ladder *within the 5x5 view* and uniform acting beyond it: while the
  key is in view it steps along a shortest path onto it; while it holds the key with the chest in view it walks to
  the chest and opens it; otherwise it acts as without ``--seek``. What a Motif policy could reach if it had
  learnt everything R_psi can teach about what it sees and nothing about where unseen things are.
- ``--field SIGMA``: each cell of each episode gets action probabilities of its own, softmax(SIGMA * N(0, 1)) per
  action, fixed for the episode: a policy near uniform on average whose per-state preferences are noise (a learnt
  policy where its values are flat), whose marginal action frequencies stay near uniform while its flow has
  sinks. The mean entropy of those per-cell probabilities is printed.
- ``--mix U``: each step, with probability U, a uniform action instead of all of the above: a policy mixed with
  uniform acting (an actor's unimix of U).
- ``--persist P``: each non-seeking step repeats the previous action with probability P (else draws as usual): a
  walk that goes straight for a while, the simplest search that covers more ground than a uniform one.

    python benchmarks/random_reach.py minihack:KeyChest --seeds 0 1 2 --obs symbolic --seek --persist 0.8
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


class Scorer:
    """R_psi's running mean over the frames it is given, scored in batches (as a run's summary scores them)."""

    def __init__(self, motif_dir: str, batch: int = 1024) -> None:
        from sensei.motif.model import load_reward_model

        self.model = load_reward_model(motif_dir, device="cpu")
        self.view = self.model.metadata.get("train_view", "main")
        self.batch, self.frames, self.vectors = batch, [], []
        self.total, self.count = 0.0, 0

    def add(self, obs: dict, info: dict) -> None:
        self.frames.append(info["frames"][self.view])
        self.vectors.append(obs.get("vector"))
        if len(self.frames) >= self.batch:
            self.flush()

    def flush(self) -> None:
        if not self.frames:
            return
        vector = None if self.vectors[0] is None else np.stack(self.vectors)
        scores = self.model.score(np.stack(self.frames), vector, normalize=False).astype(np.float64)
        self.total, self.count = self.total + float(scores.sum()), self.count + len(scores)
        self.frames, self.vectors = [], []

    def result(self) -> dict:
        self.flush()
        mean = self.total / max(self.count, 1)
        return {"mean": mean, "frames": self.count, "mean_standardized": float(self.model.stats.standardize(mean))}


def seek_action(env) -> int | None:
    """``--seek``'s move for a MiniHack key env (its ``unwrapped``) or None where it does not seek: a step down the
    shortest-path distance to the key while the key is in view, to the target while it holds the key with the
    target in view, and the task's action (KeyChest's OPEN) once next to it."""
    oracle = env._oracle_now
    if oracle["key_in_view"]:
        dist = env._dist_to_key
    elif oracle["has_key"] and oracle["target_in_view"]:
        if oracle["adjacent_target"] and env.num_moves < len(env.action_names):
            return env.num_moves  # the first action after the moves: KeyChest's OPEN
        dist = env._dist_to_target
    else:
        return None
    from sensei.envs.minihack.levels import MOVES

    x, y = env.agent_pos()
    height, width = dist.shape
    here = [dist[y + dy, x + dx] if 0 <= x + dx < width and 0 <= y + dy < height else np.inf
            for dx, dy in MOVES[:env.num_moves]]
    return int(np.argmin(here))


def random_run(env_id: str, seed: int, steps: int, obs: str, motif_dir: str | None = None,
               probs: list[float] | None = None, seek: bool = False, persist: float = 0.0,
               field: float = 0.0, mix: float = 0.0) -> dict:
    """One seed: random actions for ``steps`` env steps, uniform or drawn from ``probs`` (one per action), each
    repeating the last with probability ``persist``, and with ``seek`` :func:`seek_action` where it seeks;
    episodes with each interaction (and, with ``motif_dir``, R_psi's mean over the frames visited)."""
    from sensei.envs.base import make_env

    env = make_env(env_id, seed=seed, obs=obs)
    env.action_space.seed(seed)
    n, rng = int(env.action_space.n), np.random.default_rng(seed)
    draw = env.action_space.sample
    if probs is not None:
        if len(probs) != n or min(probs) < 0 or not sum(probs) > 0:
            raise SystemExit(f"--probs needs {n} non-negative numbers for {env_id}'s {n} actions, got {probs}")
        weights = np.asarray(probs, float) / sum(probs)
        draw = lambda: int(rng.choice(n, p=weights))  # noqa: E731
    per_cell: dict[tuple, np.ndarray] = {}
    if field:
        if probs is not None:
            raise SystemExit("--field and --probs are two ways to bias the walk: give one")

        def draw() -> int:
            pos = env.unwrapped.agent_pos() if hasattr(env.unwrapped, "agent_pos") else ()
            if pos not in per_cell:
                logits = field * rng.standard_normal(n)
                weights = np.exp(logits - logits.max())
                per_cell[pos] = weights / weights.sum()
            return int(rng.choice(n, p=per_cell[pos]))
    entropies: list[float] = []
    if not 0.0 <= mix <= 1.0:
        raise SystemExit(f"--mix is a probability in [0, 1], got {mix}")
    if not 0.0 <= persist < 1.0:
        raise SystemExit(f"--persist is a probability in [0, 1), got {persist}")
    if seek and not hasattr(env.unwrapped, "_dist_to_key"):
        raise SystemExit(f"--seek needs a MiniHack key env (minihack:KeyChest, minihack:KeyRoom-S15), got {env_id}")
    last: list[int] = []
    repeats = 0

    def act() -> int:
        nonlocal repeats
        if mix and rng.random() < mix:
            action = int(rng.integers(n))
        else:
            action = seek_action(env.unwrapped) if seek else None
        if action is None:
            action = last[0] if last and persist and rng.random() < persist else int(draw())
        repeats += bool(last) and action == last[0]
        last[:] = [action]
        return action
    scorer = Scorer(motif_dir) if motif_dir else None
    first, info = env.reset(seed=seed)
    if scorer:
        scorer.add(first, info)
    episodes, with_event, events = 0, {}, {}
    seen: set[str] = set()
    for _ in range(steps):
        next_obs, _, terminated, truncated, info = env.step(act())
        if scorer:
            scorer.add(next_obs, info)
        for name, happened in info.get("interactions", {}).items():
            with_event.setdefault(name, 0)
            events.setdefault(name, 0)
            if happened:
                events[name] += 1
                seen.add(name)
        if terminated or truncated:
            entropies += [float(-(p * np.log(p)).sum()) for p in per_cell.values()]
            per_cell.clear()
            episodes += 1
            for name in seen:
                with_event[name] += 1
            seen = set()
            first, info = env.reset()
            if scorer:
                scorer.add(first, info)
    env.close()
    out = {"episodes": episodes, "with_event": with_event, "events": events, "repeat_share": repeats / max(steps, 1)}
    if field:
        out["field_entropy"] = float(np.mean(entropies)) if entropies else float("nan")
    if scorer:
        out["r_psi"] = scorer.result()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env")
    parser.add_argument("--steps", type=int, default=64500, help="env steps per seed (the evidence runs: 64500)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--obs", default="pixels")
    parser.add_argument("--motif", nargs="+", default=None, metavar="DIR",
                        help="one R_psi folder per seed (in --seeds' order): also R_psi's mean over the frames")
    parser.add_argument("--probs", type=float, nargs="+", default=None, metavar="P",
                        help="draw each action from these probabilities (one per action, normalised) instead of "
                             "uniformly")
    parser.add_argument("--seek", action="store_true",
                        help="MiniHack: walk onto the key while it is in view, to the chest (and open it) while "
                             "holding the key with the chest in view; act as otherwise elsewhere")
    parser.add_argument("--field", type=float, default=0.0, metavar="SIGMA",
                        help="per cell and episode, fixed action probabilities softmax(SIGMA * N(0, 1))")
    parser.add_argument("--mix", type=float, default=0.0, metavar="U",
                        help="with probability U a uniform action instead (a policy mixed with uniform acting)")
    parser.add_argument("--persist", type=float, default=0.0, metavar="P",
                        help="repeat the previous action with probability P (a straighter walk)")
    args = parser.parse_args(argv)
    if args.motif and len(args.motif) != len(args.seeds):
        parser.error(f"--motif needs one R_psi folder per seed: {len(args.seeds)} seeds, {len(args.motif)} folders")
    per = 1000.0 / args.steps
    for k, seed in enumerate(args.seeds):
        start = time.perf_counter()
        run = random_run(args.env, seed, args.steps, args.obs, args.motif[k] if args.motif else None, args.probs,
                         args.seek, args.persist, args.field, args.mix)
        cells = ", ".join(f"{name} {count} ({count * per:.3f}/1k steps; {run['events'][name]} events)"
                          for name, count in sorted(run["with_event"].items()))
        print(f"{args.env} seed {seed}: {run['episodes']} episodes in {args.steps} steps "
              f"({time.perf_counter() - start:.0f} s, {run['repeat_share']:.2f} of actions repeated"
              + (f", per-cell entropy {run['field_entropy']:.3f} nats" if "field_entropy" in run else "") + "); "
              f"episodes with {cells}", flush=True)
        if "r_psi" in run:
            r = run["r_psi"]
            print(f"  R_psi over {r['frames']} frames: mean {r['mean']:.3f}, "
                  f"standardised {r['mean_standardized']:+.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
