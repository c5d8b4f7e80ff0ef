"""Does the world model's prior predict picking up the key? Open-loop checks at a run's key pickups.

A policy trained in imagination can only go for the key if the imagined states get it: the prior, rolled
forward with the actions the agent really took, must turn the "holding the key" flag on where the real episode
did, and keep it on. For every key pickup (the observation vector's first flag turning on) in the last
``--held`` stored episodes of RUN this filters the episode through the world model up to ``--ctx`` steps before
the pickup, then rolls the prior forward ``--samples`` times with the real actions until ``--after`` steps past
it, and prints:

* ``post_moved`` / ``prior_moved``: (symbolic runs) of the crop's cells that change from one step to the next,
  the share the posterior decodes right, and the share the one-step prior (from the last posterior state and
  the real action) gets right: copying the last crop scores 0, so this is how much of the moves it has learnt;
* ``key_cell``: (symbolic runs) the share of pickups where the posterior's decoded crop, one step before,
  shows the right id in the cell the agent then moves into (does the model see the key it is about to take?);
* ``key_seen`` / ``chest_seen``: (symbolic runs) of all held-out cells that show the key (the chest), the share
  the posterior decodes as the key (the chest); a line after the numbers lists the ids the posterior decodes
  worst, with how often each occurs (is an object missing from the model altogether?);
* ``vec_at``: the share of samples whose vector decoder says "holding" (p > 0.5) at the pickup step;
* ``vec_keep``: the share of (sample, step) pairs after the pickup that still say so;
* ``rsem_keep``: the share of those whose predicted r_sem is above half the real jump (stored r_sem);
* ``held_keep``: from every 40th step where the key is held (and stays held 15 more steps), the share of
  samples whose prior, rolled on 15 steps with the real actions, still says "holding" (does imagination keep
  the key once it has it?);
* ``post_err_key`` / ``post_err_other``: the r_sem head's mean absolute error on the posterior, on steps with
  and without the key (is the head itself right where the observation is known?).

Two uses::

    python benchmarks/wm_key_check.py RUN                      # the run's own trained world model
    python benchmarks/wm_key_check.py RUN --train 3000 [--set agent.stoch=32 ...] [--eval-every 1000] [--save W]
    python benchmarks/wm_key_check.py RUN --load W [--set ...]  # check saved weights again

The second trains a fresh world model of RUN's config (plus the overrides) on RUN's stored episodes but the
held-out ones, world-model loss only (no ensemble, no policy: a cheap screen of world-model levers on fixed
data), and checks it every ``--eval-every`` updates; ``--pickup-frac F`` makes a share F of each batch's
sequences hold a key pickup (is the pickup unlearnt because it is rare?); ``--on-train N`` checks the first N
training episodes as well (a model that has memorised its episodes scores far higher there than on the held-out
ones). Needs a run of a MiniHack key env
with ``vector`` stored; the r_sem numbers need ``r_sem`` too (a ``motif`` or ``sensei`` run), else they read
nan.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

KEYS = ("action", "reward", "is_first", "is_terminal", "vector")  # plus r_sem where the run stores it


def _prior_rollout(wm: Any, deter: Any, stoch: Any, actions: Any, samples: int) -> list[Any]:
    """The features of ``samples`` prior rollouts from the posterior state (1, deter) / (1, stoch), one per action
    of ``actions`` (T, A): ``actions[i]`` is the action before state i + 1, as :meth:`RSSM.observe` reads them."""
    d, z = deter.repeat(samples, 1), stoch.repeat(samples, 1)
    feats = []
    for action in actions.float():
        d = wm.rssm.dynamics(d, z, action.expand(samples, -1))
        z = wm.rssm.sample(wm.rssm.prior(d))
        feats.append(wm.feat(d, z))
    return feats


def check(wm: Any, held: list[Any], obs_key: str, ctx: int, after: int, samples: int,
          recall_by_id: dict[int, tuple[int, float]] | None = None) -> dict[str, float]:
    """The open-loop numbers of the module docstring over ``held`` episodes; ``recall_by_id`` (symbolic runs), if
    given, is filled with every cell id's (occurrences, share the posterior decodes right)."""
    import torch

    at, keep, rkeep, held_keep, err_key, err_other, key_cell = [], [], [], [], [], [], []
    seen: dict[int, list[int]] = {}  # cell id -> [occurrences, decoded right] over the held-out steps
    prior_moved: list[bool] = []
    post_moved: list[bool] = []
    with torch.no_grad():
        for episode in held:
            v = episode.values
            flag = v["vector"].reshape(len(v["vector"]), -1)[:, 0] > 0.5
            data = {k: torch.as_tensor(v[k]).unsqueeze(0) for k in (obs_key, *KEYS)}
            deter, stoch, _ = wm.rssm.observe(wm.embed(data), data["action"].float(), data["is_first"].bool())
            rsem = "r_sem" in v and "r_sem" in wm.heads  # a run without R_psi (random data) has no r_sem
            if rsem:
                error = np.abs(wm.predict("r_sem", wm.feat(deter[0], stoch[0])).float().numpy() - v["r_sem"])
                err_key += error[flag].tolist()
                err_other += error[~flag].tolist()
            held_starts = [s for s in np.flatnonzero(flag).tolist() if s + 16 <= len(flag) and flag[s:s + 16].all()]
            for start in held_starts[::40]:
                last = _prior_rollout(wm, deter[:, start], stoch[:, start], data["action"][0, start + 1:start + 16],
                                      samples)[-1]
                held_keep.append(float((torch.sigmoid(wm.vector_decoder(last).float())[:, 0] > 0.5).float().mean()))
            decoded = wm.decode(wm.feat(deter[0], stoch[0])).numpy() if obs_key == "cells" else None
            if decoded is not None:  # the one-step prior on the cells that changed (the copy of the last crop: 0)
                guess = wm.decode(wm.feat(deter[0], wm.rssm.sample(wm.rssm.prior(deter[0])))).numpy()
                cells = v["cells"].reshape(len(flag), -1)
                changed = (cells[1:] != cells[:-1]) & ~v["is_first"][1:, None].astype(bool)
                prior_moved += (guess[1:] == cells[1:])[changed].tolist()
                post_moved += (decoded[1:] == cells[1:])[changed].tolist()
                for cell_id, count, right in zip(*_id_counts(cells, decoded)):
                    tally = seen.setdefault(cell_id, [0, 0])
                    tally[0] += count
                    tally[1] += right
            for t in (np.flatnonzero(flag[1:] & ~flag[:-1]) + 1).tolist():
                cell = _cell_moved_into(v, t) if decoded is not None else None
                if cell is not None:  # the key's cell, one step before the move onto it
                    key_cell.append(float(decoded[t - 1][cell] == v["cells"][t - 1].reshape(-1)[cell]))
                start = t - ctx
                if start < 4 or t + after > len(flag):
                    continue
                feats = _prior_rollout(wm, deter[:, start], stoch[:, start], data["action"][0, start + 1:t + after],
                                       samples)
                # (steps, samples); row ctx - 1 is the pickup
                flags_a = np.stack([torch.sigmoid(wm.vector_decoder(f).float())[:, 0].numpy() for f in feats])
                at.append(float((flags_a[ctx - 1] > 0.5).mean()))
                keep.append(float((flags_a[ctx:] > 0.5).mean()))
                if rsem:
                    before = float(v["r_sem"][start - 3:start + 1].mean())
                    jump = float(v["r_sem"][t:t + after].mean()) - before
                    rsem_a = np.stack([wm.predict("r_sem", f).float().numpy() for f in feats])
                    rkeep.append(float((rsem_a[ctx - 1:] > before + jump / 2).mean()))
    def mean(values: list[float]) -> float:
        return float(np.mean(values)) if values else float("nan")

    def recall(cell_id: int) -> float:
        count, right = seen.get(cell_id, (0, 0))
        return right / count if count else float("nan")

    from sensei.envs.minihack.nethack import CHEST_GLYPH, GLYPH_TO_CELL, KEY_GLYPH

    if recall_by_id is not None:
        recall_by_id.update({cell_id: (count, right / count) for cell_id, (count, right) in seen.items()})
    return {"pickups": float(len(at)), "post_moved": mean(post_moved), "prior_moved": mean(prior_moved),
            "key_cell": mean(key_cell), "key_seen": recall(int(GLYPH_TO_CELL[KEY_GLYPH])),
            "chest_seen": recall(int(GLYPH_TO_CELL[CHEST_GLYPH])), "vec_at": mean(at), "vec_keep": mean(keep),
            "rsem_keep": mean(rkeep), "held_keep": mean(held_keep), "post_err_key": mean(err_key),
            "post_err_other": mean(err_other)}


def _id_counts(cells: np.ndarray, decoded: np.ndarray) -> tuple[list[int], list[int], list[int]]:
    """For every id in ``cells`` (T, cells): the id, how often it occurs, how often ``decoded`` has it there."""
    ids, counts = np.unique(cells, return_counts=True)
    right = [int(((cells == i) & (decoded == i)).sum()) for i in ids]
    return ids.tolist(), counts.tolist(), right


def _worst_ids(recall_by_id: dict[int, tuple[int, float]], count: int = 6) -> str:
    """The ``count`` ids the posterior decodes worst, as ``id: recall (occurrences)``."""
    worst = sorted(recall_by_id.items(), key=lambda item: item[1][1])[:count]
    return "worst ids: " + ", ".join(f"{i}: {r:.2f} ({n})" for i, (n, r) in worst)


#: MiniHack's moves as (row, col) steps: up, right, down, left (actions 0..3).
MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))


def _cell_moved_into(values: dict[str, np.ndarray], t: int) -> int | None:
    """The flat index in the crop of step ``t - 1`` of the cell the agent moved into at step ``t`` (the key's
    cell before a pickup), or None when the action at ``t`` is no move."""
    action = int(np.argmax(values["action"][t]))
    rows, cols = values["cells"].shape[-2:]
    if action >= len(MOVES):
        return None
    row, col = rows // 2 + MOVES[action][0], cols // 2 + MOVES[action][1]
    return row * cols + col


def _pickup_starts(arrays: dict[str, np.ndarray], length: int) -> np.ndarray:
    """Start steps of every length-``length`` window that holds a key pickup (the flag turning on within an
    episode) at any place after its first step, so the model sees the step before it too."""
    flag = arrays["vector"].reshape(len(arrays["vector"]), -1)[:, 0] > 0.5
    first = arrays["is_first"].astype(bool)
    pickup = np.flatnonzero(flag[1:] & ~flag[:-1] & ~first[1:]) + 1
    starts = (pickup[:, None] - np.arange(1, length)).reshape(-1)
    return starts[(starts >= 0) & (starts <= len(flag) - length)]


def _report(label: str, wm: Any, held: list[Any], obs_key: str, args: argparse.Namespace) -> str:
    """:func:`check`'s numbers as one line, and for a symbolic model a second one with the worst-decoded ids."""
    recall_by_id: dict[int, tuple[int, float]] = {}
    result = check(wm, held, obs_key, args.ctx, args.after, args.samples, recall_by_id)
    line = f"{label}: " + " ".join(f"{k} {v:.0f}" if k == "pickups" else f"{k} {v:.3f}" for k, v in result.items())
    return f"{line}\n  {_worst_ids(recall_by_id)}" if recall_by_id else line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="an exploration run folder with vector and r_sem in its replay")
    parser.add_argument("--held", type=int, default=30, help="check on the last N stored episodes")
    parser.add_argument("--ctx", type=int, default=1, help="steps before each pickup where the prior takes over")
    parser.add_argument("--after", type=int, default=10, help="steps after the pickup to roll on")
    parser.add_argument("--samples", type=int, default=8, help="prior rollouts per pickup")
    parser.add_argument("--train", type=int, default=0, help="train a fresh world model this many updates first")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides (--train)")
    parser.add_argument("--eval-every", type=int, default=0, help="with --train: check every N updates too")
    parser.add_argument("--pickup-frac", type=float, default=0.0,
                        help="with --train: this share of each batch's sequences contain a key pickup (a rarity test)")
    parser.add_argument("--save", type=Path, help="with --train: write the trained world model's weights here")
    parser.add_argument("--load", type=Path, help="check world-model weights --save wrote (with the same --set)")
    parser.add_argument("--on-train", type=int, default=0, metavar="N",
                        help="with --train / --load: check on the first N training episodes too (memorised or read?)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.ctx < 1:
        parser.error("--ctx must be >= 1")

    import torch

    from sensei.agent import Agent
    from sensei.config import read_config
    from sensei.config.loader import apply_changes
    from sensei.data import reader
    from sensei.envs.base import make_env
    from sensei.trained import agent_from

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    if not args.train and not args.load:
        agent = agent_from(args.run, device="cpu").agent
        obs_key = agent.world_model.obs_key
        held = list(reader.iter_episodes(args.run, (obs_key, *KEYS, "r_sem")))[-args.held:]
        print(_report(f"{args.run.name} (its own world model)", agent.world_model, held, obs_key, args), flush=True)
        return 0

    cfg = read_config(args.run / "config.yaml")
    cfg = apply_changes(cfg, args.set)
    cfg.agent.threads = args.threads
    env = make_env(cfg.env.id, max_steps=cfg.env.max_steps, obs=cfg.env.obs, **cfg.env.kwargs)
    agent = Agent(env.observation_space, env.action_space, cfg)  # type: ignore[arg-type]
    env.close()  # type: ignore[no-untyped-call]
    wm, obs_key = agent.world_model, agent.world_model.obs_key
    episodes = list(reader.iter_episodes(args.run, (obs_key, *KEYS, "r_sem")))
    train, held = episodes[:-args.held], episodes[-args.held:]
    if args.load:
        wm.load_state_dict(torch.load(args.load))
        print(_report(f"{args.load}", wm, held, obs_key, args), flush=True)
        if args.on_train:
            print(_report(f"{args.load} on {args.on_train} training episodes", wm, train[:args.on_train], obs_key,
                          args), flush=True)
        return 0
    keys = [k for k in (obs_key, *KEYS, "r_sem") if k in train[0].values]
    arrays = {k: np.concatenate([e.values[k] for e in train]) for k in keys}
    steps, batch, length = len(arrays["is_first"]), cfg.agent.batch_size, cfg.agent.batch_length
    holding = float((arrays["vector"].reshape(steps, -1)[:, 0] > 0.5).mean())
    print(f"{args.run.name}: {steps} training steps ({holding:.1%} holding the key), {len(held)} held-out episodes, "
          f"B{batch} x T{length}, overrides {args.set or 'none'}", flush=True)
    rng = np.random.default_rng(args.seed)
    pickups = _pickup_starts(arrays, length)
    hot = int(round(args.pickup_frac * batch)) if len(pickups) else 0
    print(f"{len(pickups)} windows of the training steps hold a pickup; {hot} of {batch} sequences per batch are such "
          "windows", flush=True)
    started = time.time()
    for update in range(1, args.train + 1):
        starts = rng.integers(0, steps - length, batch)
        if hot:  # a pickup at a uniformly drawn place in the sequence
            starts[:hot] = rng.choice(pickups, hot)
        rows = starts[:, None] + np.arange(length)
        sampled = {k: arrays[k][rows] for k in keys}  # copies: the replay's own arrays stay as they are
        sampled["is_first"][:, 0] = True  # a sequence starts fresh, as Replay.sample does
        data = agent._prepare({k: torch.as_tensor(v) for k, v in sampled.items()})  # the train step's dtypes
        with agent._autocast():
            loss, parts, _ = agent.steps.world_model_loss(data)
        agent.optimizers["world_model"].step(loss)
        if update == args.train or (args.eval_every and update % args.eval_every == 0):
            losses = " ".join(f"{k} {float(v.detach()):.3f}" for k, v in parts.items())
            print(f"update {update} ({time.time() - started:.0f} s): {losses}", flush=True)
            print(_report(f"update {update}", wm, held, obs_key, args), flush=True)
            if args.on_train:
                print(_report(f"update {update}, {args.on_train} training episodes", wm, train[:args.on_train],
                              obs_key, args), flush=True)
    if args.save:
        torch.save(wm.state_dict(), args.save)
    return 0


if __name__ == "__main__":
    sys.exit(main())
