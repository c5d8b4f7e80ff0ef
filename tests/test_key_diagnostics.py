"""The gate-c diagnostics of benchmarks/: the open-loop key check reads the step where the real pickup happened."""

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from sensei.motif.model import RewardStats

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _CountingModel:
    """A world model whose state counts the "pick up" actions (action 0) taken: its prior says "holding the
    key" from the step whose action is the pickup on, exactly when the check indexes actions as observe does."""

    heads = {"r_sem": None}

    def __init__(self):
        self.rssm = SimpleNamespace(
            observe=lambda embed, action, is_first: (embed, embed, None),
            dynamics=lambda d, z, action: d + action[:, :1],
            prior=lambda d: d, sample=lambda p: p)

    def embed(self, data):
        return data["vector"].float()

    def feat(self, d, z):
        return d

    def vector_decoder(self, feat):
        return (feat - 0.5) * 20.0

    def predict(self, name, feat):
        return feat[..., 0] * 10.0

    def decode(self, feat):  # every cell decoded as id 0, what the episodes' crops hold
        return torch.zeros(len(feat), 25, dtype=torch.long)


def _episode(length, pickup):
    flag = (np.arange(length) >= pickup).astype(np.float32)[:, None]
    action = np.zeros((length, 2), np.float32)
    action[:, 1] = 1.0
    action[pickup] = [1.0, 0.0]  # the move onto the key: the action *before* observation ``pickup``
    values = {"vector": flag, "action": action, "is_first": np.arange(length) == 0, "r_sem": flag[:, 0] * 10.0,
              "reward": np.zeros(length, np.float32), "is_terminal": np.zeros(length, bool),
              "cells": np.zeros((length, 5, 5), np.uint8)}
    return SimpleNamespace(values=values)


def test_the_open_loop_check_counts_a_pickup_the_prior_predicts_with_the_real_actions_and_not_a_blind_one():
    check = _load("wm_key_check").check
    held = [_episode(60, 25), _episode(60, 40)]
    with torch.no_grad():
        for ctx in (1, 5):
            result = check(_CountingModel(), held, "cells", ctx=ctx, after=10, samples=4)
            assert result["pickups"] == 2
            assert result["vec_at"] == 1.0 and result["vec_keep"] == 1.0 and result["rsem_keep"] == 1.0
            assert result["held_keep"] == 1.0 and result["post_err_key"] == 0.0
            assert result["key_cell"] == 1.0

    class Blind(_CountingModel):  # a prior that never turns the flag on, though the posterior reads it
        def vector_decoder(self, feat):
            return (feat - 1.5) * 20.0

    blind = check(Blind(), held, "cells", ctx=1, after=10, samples=4)
    assert blind["vec_at"] == 0.0 and blind["vec_keep"] == 0.0 and blind["held_keep"] == 0.0


def test_the_key_check_names_the_cell_moved_into_and_runs_without_r_sem():
    module = _load("wm_key_check")
    action = np.eye(5, dtype=np.float32)[[0, 1, 2, 3, 4]]
    values = {"action": action, "cells": np.zeros((5, 5, 5), np.uint8)}
    # up, right, down, left from the centre (2, 2) of a 5 x 5 crop; OPEN (4) moves nowhere
    assert [module._cell_moved_into(values, t) for t in range(5)] == [7, 13, 17, 11, None]

    class NoReward(_CountingModel):  # random data: no R_psi, so neither r_sem stored nor an r_sem head
        heads = {}

        def decode(self, feat):  # a model that does not see the key's cell
            return torch.ones(len(feat), 25, dtype=torch.long)

    held = [_episode(60, 25)]
    for episode in held:
        del episode.values["r_sem"]
    result = module.check(NoReward(), held, "cells", ctx=1, after=10, samples=4)
    assert result["vec_at"] == 1.0 and result["key_cell"] == 0.0
    assert np.isnan(result["rsem_keep"]) and np.isnan(result["post_err_key"])


def test_pickup_windows_hold_the_pickup_after_their_first_step():
    module = _load("wm_key_check")
    flag = np.zeros(20, np.float32)
    flag[8:] = 1.0
    is_first = np.zeros(20, bool)
    is_first[[0, 12]] = True
    flag[12:14] = 0.0  # a new episode at 12 starts without the key: its first held step (14) is a pickup too
    starts = module._pickup_starts({"vector": flag[:, None], "is_first": is_first}, length=4)
    assert sorted(starts.tolist()) == [5, 6, 7, 11, 12, 13]


def test_the_key_check_tells_which_ids_the_posterior_decodes_and_which_it_misses():
    module = _load("wm_key_check")
    from sensei.envs.minihack.nethack import GLYPH_TO_CELL, KEY_GLYPH

    key = int(GLYPH_TO_CELL[KEY_GLYPH])
    held = [_episode(60, 25)]
    held[0].values["cells"][10:20, 0, 1] = key  # the key in view for 10 steps; the model decodes id 0 everywhere
    recall: dict[int, tuple[int, float]] = {}
    result = module.check(_CountingModel(), held, "cells", ctx=1, after=10, samples=4, recall_by_id=recall)
    assert result["key_seen"] == 0.0 and np.isnan(result["chest_seen"])  # no chest in these crops
    assert recall == {0: (60 * 25 - 10, 1.0), key: (10, 0.0)}  # every held-out cell: (occurrences, recall)
    assert module._worst_ids(recall).startswith(f"worst ids: {key}: 0.00 (10), 0: 1.00")



class _MeanPixelModel:
    """An R_psi stand-in: a frame's score is its mean pixel value; training-set mean 10, std 2."""

    metadata = {"train_view": "main"}
    stats = RewardStats(mean=10.0, std=2.0)

    def __init__(self):
        self.calls = []

    def score(self, frames, vector, normalize=True):
        assert not normalize and vector is not None and len(vector) == len(frames)
        self.calls.append(len(frames))
        return frames.reshape(len(frames), -1).mean(axis=1).astype(np.float32)


def test_random_reach_scores_every_visited_frame_with_the_seeds_r_psi(monkeypatch):
    reach = _load("random_reach")
    model = _MeanPixelModel()
    seen, real = [], reach.Scorer

    def scorer(motif_dir):
        made = real.__new__(real)
        made.model, made.view, made.batch, made.frames, made.vectors = model, "main", 7, [], []
        made.total, made.count = 0.0, 0
        original = made.add

        def add(obs, info):
            seen.append(float(info["frames"]["main"].mean()))
            original(obs, info)
        made.add = add
        return made

    monkeypatch.setattr(reach, "Scorer", scorer)
    run = reach.random_run("minigrid:Empty-5x5", seed=0, steps=30, obs="pixels", motif_dir="R_PSI")
    assert run["r_psi"]["frames"] == len(seen) == 30 + 1 + run["episodes"]  # every step, every reset frame
    assert sum(model.calls) == len(seen) and max(model.calls) == 7  # batched, the rest flushed at the end
    mean = float(np.mean(seen))
    assert np.isclose(run["r_psi"]["mean"], mean) and np.isclose(run["r_psi"]["mean_standardized"], (mean - 10) / 2)
    assert "r_psi" not in reach.random_run("minigrid:Empty-5x5", seed=0, steps=5, obs="pixels")


def test_reach_stats_tells_a_settled_failed_episode_from_a_searching_one_and_times_the_pickup():
    module = _load("reach_stats")

    def episode(xs, ys, key_at=None, in_view=None):
        n = len(xs)
        has_key = np.zeros(n, np.float32)
        if key_at is not None:
            has_key[key_at:] = 1.0
        view = np.zeros(n, np.float32) if in_view is None else in_view.astype(np.float32)
        return {"oracle/has_key": has_key, "oracle/target_in_view": view,
                "oracle/agent_x": np.asarray(xs, np.float32), "oracle/agent_y": np.asarray(ys, np.float32)}

    walk = np.arange(40)
    searching = episode(walk % 20, walk // 20)                      # second half: 20 distinct cells
    corner = episode(np.r_[walk[:20] % 20, [3, 4] * 10], np.zeros(40))  # second half: 2 cells
    at_chest = episode(np.r_[walk[:20], [7] * 20], np.zeros(40), in_view=np.r_[np.zeros(20), np.ones(20)])
    fetched = episode(walk, walk, key_at=12)
    rows = [module.episode_reach(e) for e in (searching, corner, at_chest, fetched)]
    assert [r["late_cells"] for r in rows] == [20, 2, 1, 20]
    assert [r["t_key"] for r in rows] == [None, None, None, 12]
    assert rows[2]["late_target_in_view"] == 1.0 and rows[0]["late_target_in_view"] == 0.0

    assert "late_action_kl" not in rows[0]  # no actions stored: no action numbers

    # actions: one-hot, the one stored with a step led to it; the second half of 40 (41) steps starts at step 20,
    # its actions at step 21
    one_hot = np.eye(5, dtype=np.float32)
    drifting = dict(corner, action=one_hot[np.r_[np.arange(20) % 5, [0] * 20]])       # late: always action 0
    uniform = dict(episode(np.arange(41), np.zeros(41)), action=one_hot[np.arange(41) % 5])  # late: each 4 times
    late = [module.episode_reach(e) for e in (drifting, uniform)]
    assert np.isclose(late[0]["late_action_kl"], np.log(5)) and np.isclose(late[1]["late_action_kl"], 0.0)
    assert late[1]["late_stay"] == 0.0  # the searching walk moves every step
    assert np.isclose(late[0]["late_stay"], 0.0)  # the corner walk alternates between two cells: moves too
    parked = dict(drifting, **{"oracle/agent_x": np.r_[walk[:20] % 20, [3] * 20].astype(np.float32)})
    assert module.episode_reach(parked)["late_stay"] == 1.0
    with_actions = module.summarize(late)
    assert np.isclose(with_actions["failed_late_action_kl_median"], np.log(5) / 2)

    summary = module.summarize(rows)
    assert np.isnan(summary["failed_late_action_kl_median"])
    assert summary["episodes"] == 4 and summary["key_share"] == 0.25 and summary["failed"] == 3
    assert summary["t_key_quartiles"] == [12.0, 12.0, 12.0]
    assert summary["failed_late_cells_median"] == 2.0 and summary["failed_late_cells_range"] == [1, 20]
    assert summary["failed_settled_at_target"] == 1


def test_value_ladder_groups_each_steps_values_by_the_chosen_key(monkeypatch):
    import sensei.trained
    from sensei.data import reader

    module = _load("value_ladder")

    class Critic(torch.nn.Module):  # the value of a step: its feature's first entry x 100
        def forward(self, feat):
            return feat[..., :1] * 100.0

    world_model = SimpleNamespace(
        obs_key="cells", vector_dim=1, heads={"r_sem": None},
        embed=lambda data: data["vector"].float(),
        rssm=SimpleNamespace(observe=lambda embed, action, is_first: (embed, embed, None)),
        feat=lambda deter, stoch: deter, predict=lambda name, feat: feat[..., 0] * 10.0)
    actor = SimpleNamespace(log_prob_entropy=lambda feat, action: (None, torch.full((len(feat),), 0.5)))
    ac = SimpleNamespace(critics={"r_sem": Critic()}, twohot=SimpleNamespace(decode=lambda x: x[..., 0]), actor=actor)
    agent = SimpleNamespace(world_model=world_model, expl_ac=ac, task_ac=None, action_dim=2)
    monkeypatch.setattr(sensei.trained, "agent_from", lambda run_dir, device: SimpleNamespace(agent=agent))

    flag = np.array([0, 0, 1, 1, 1], np.float32)
    values = {"cells": np.zeros((5, 5, 5), np.uint8), "action": np.zeros((5, 2), np.float32),
              "is_first": np.arange(5) == 0, "vector": flag[:, None], "r_sem": flag * 3.0,
              "oracle_score": np.array([0, 1, 2, 2, 2], np.float32),
              "oracle/dist_to_key": np.array([2, 1, 0, 0, 0], np.float32)}
    episodes = [SimpleNamespace(values=values)] * 3
    asked = []

    def iter_episodes(run_dir, keys):
        asked.append(tuple(keys))
        return iter(episodes)

    monkeypatch.setattr(reader, "iter_episodes", iter_episodes)
    by_rung = module.run_ladder(Path("RUN"), episodes=2, by="oracle_score")
    assert set(by_rung) == {0, 1, 2} and by_rung[2]["steps"] == 6 and by_rung[0]["steps"] == 2  # last 2 episodes
    assert by_rung[2]["V r_sem"] == 100.0 and by_rung[0]["V r_sem"] == 0.0
    assert by_rung[2]["head r_sem"] == 10.0 and by_rung[2]["stored r_sem"] == 3.0 and by_rung[1]["entropy"] == 0.5
    by_distance = module.run_ladder(Path("RUN"), episodes=2, by="oracle/dist_to_key")
    assert {k: v["steps"] for k, v in by_distance.items()} == {0: 6, 1: 2, 2: 2}
    assert "oracle_score" not in asked[-1] and "oracle/dist_to_key" in asked[-1]  # the grouping key read once


def test_random_reach_with_probabilities_acts_only_as_they_allow():
    reach = _load("random_reach")
    only_open = reach.random_run("minihack:KeyChest", seed=0, steps=1600, obs="symbolic", probs=[0, 0, 0, 0, 1])
    assert only_open["episodes"] == 2 and only_open["with_event"]["key_picked_up"] == 0  # OPEN alone never moves
    moves = reach.random_run("minihack:KeyChest", seed=0, steps=1600, obs="symbolic", probs=[1, 1, 1, 1, 0])
    assert moves["with_event"]["key_picked_up"] >= 1 and moves["events"]["chest_opened"] == 0  # never OPEN
    import pytest

    with pytest.raises(SystemExit, match="needs 5 non-negative numbers"):
        reach.random_run("minihack:KeyChest", seed=0, steps=10, obs="symbolic", probs=[1, 1])


def test_random_reach_seek_walks_onto_the_key_in_view_and_persist_repeats_actions():
    reach = _load("random_reach")
    from sensei.envs.base import make_env

    env = make_env("minihack:KeyChest", seed=0, obs="symbolic")
    env.reset(seed=0)
    u, seeks = env.unwrapped, 0
    for _ in range(3000):  # wherever seek_action moves, the key (or, held, the chest) comes one step nearer
        action = reach.seek_action(u)
        if action is None:
            _, _, terminated, truncated, _ = env.step(int(env.action_space.sample()))
        else:
            seeks += 1
            before = u._oracle_now
            _, _, terminated, truncated, _ = env.step(action)
            after = u._oracle_now
            if before["key_in_view"]:
                assert after["has_key"] or after["dist_to_key"] == before["dist_to_key"] - 1
            elif action < u.num_moves:
                assert after["dist_to_target"] == before["dist_to_target"] - 1
            else:
                assert terminated and after["success"]  # OPEN next to the chest with the key
        if terminated or truncated:
            env.reset()
    assert seeks > 0
    env.close()
    plain = reach.random_run("minihack:KeyChest", seed=1, steps=8000, obs="symbolic")
    seek = reach.random_run("minihack:KeyChest", seed=1, steps=8000, obs="symbolic", seek=True)
    # seen keys are never left behind and seen chests are opened: no fewer pickups, more chests
    assert seek["events"]["key_picked_up"] >= plain["events"]["key_picked_up"]
    assert seek["events"]["chest_opened"] > plain["events"]["chest_opened"]
    import pytest

    with pytest.raises(SystemExit, match="needs a MiniHack key env"):
        reach.random_run("minigrid:Empty-5x5", seed=0, steps=5, obs="pixels", seek=True)
    with pytest.raises(SystemExit, match="probability in"):
        reach.random_run("minihack:KeyChest", seed=0, steps=5, obs="symbolic", persist=1.0)
    straight = reach.random_run("minihack:KeyChest", seed=0, steps=2000, obs="symbolic", persist=0.9)
    uniform = reach.random_run("minihack:KeyChest", seed=0, steps=2000, obs="symbolic")
    assert straight["repeat_share"] > 0.85 and abs(uniform["repeat_share"] - 0.2) < 0.05  # 1/5 by chance


def test_random_reach_field_gives_each_cell_fixed_noisy_preferences():
    reach = _load("random_reach")
    weak = reach.random_run("minihack:KeyChest", seed=0, steps=1600, obs="symbolic", field=0.1)
    strong = reach.random_run("minihack:KeyChest", seed=0, steps=1600, obs="symbolic", field=5.0)
    assert np.log(5) - 0.02 < weak["field_entropy"] < np.log(5) and strong["field_entropy"] < 0.8
    # near-deterministic per cell: the same cell repeats its action, so the walk falls into a loop or a bump
    assert strong["repeat_share"] > weak["repeat_share"] + 0.2
    assert strong["with_event"]["key_picked_up"] == 0 and "field_entropy" not in reach.random_run(
        "minihack:KeyChest", seed=0, steps=10, obs="symbolic")
    import pytest

    mixed = reach.random_run("minihack:KeyChest", seed=0, steps=1600, obs="symbolic", field=5.0, mix=0.5)
    assert mixed["repeat_share"] < strong["repeat_share"] - 0.1  # half the steps uniform: the loops break up
    with pytest.raises(SystemExit, match="probability in"):
        reach.random_run("minihack:KeyChest", seed=0, steps=5, obs="symbolic", mix=1.5)
    with pytest.raises(SystemExit, match="give one"):
        reach.random_run("minihack:KeyChest", seed=0, steps=10, obs="symbolic", field=1.0, probs=[1, 1, 1, 1, 1])
