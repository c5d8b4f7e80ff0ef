"""Coverage maps: the counts are the replay's positions; the maps render for both grid families."""

import numpy as np
import pytest

pytest.importorskip("minigrid")

from sensei.config import ReplayConfig, load_config  # noqa: E402
from sensei.data import chunks  # noqa: E402
from sensei.data.replay import Replay  # noqa: E402
from sensei.envs.base import make_env  # noqa: E402
from sensei.report.coverage import TILE_PX, coverage, map_image, plot_coverage  # noqa: E402


def _store(replay, episode, step, obs, info, is_first, action=0):
    replay.add("s-0", {
        "image": obs["image"], "vector": obs["vector"], "action": np.eye(6, dtype=np.float32)[action],
        "reward": np.float32(0.0), "is_first": is_first, "is_last": False, "is_terminal": False,
        "episode": np.int64(episode), "step": np.int32(step), "oracle_score": np.float32(info["oracle_score"]),
        "interactions": info["interactions"], "oracle": info["oracle"], "task_rewards": {}, "frames": info["frames"]})


def _random_play(run_dir, env_id="minigrid:DoorKey-5x5", steps=300, seed=0):
    """Random play stored through the replay; returns the (x, y) cells and interactions seen live."""
    env = make_env(env_id, max_steps=40)
    replay = Replay(run_dir, ReplayConfig(chunk=64))
    rng = np.random.default_rng(seed)
    cells, events = [], []
    episode, step = 0, 0
    obs, info = env.reset(seed=seed)
    _store(replay, episode, step, obs, info, True)
    cells.append(tuple(int(v) for v in env.grid_env.agent_pos))
    events.append(info["interactions"])
    for _ in range(steps):
        action = int(rng.integers(env.action_space.n))
        obs, _, terminated, truncated, info = env.step(action)
        step += 1
        _store(replay, episode, step, obs, info, False, action)
        cells.append(tuple(int(v) for v in env.grid_env.agent_pos))
        events.append(info["interactions"])
        if terminated or truncated:
            episode, step = episode + 1, 0
            obs, info = env.reset(seed=seed + episode)
            _store(replay, episode, step, obs, info, True)
            cells.append(tuple(int(v) for v in env.grid_env.agent_pos))
            events.append(info["interactions"])
    replay.flush()
    return cells, events


def test_coverage_counts_are_the_positions_the_env_was_in(tmp_path):
    cells, events = _random_play(tmp_path)
    assert len(chunks.list_chunks(tmp_path)) > 1
    cov = coverage([tmp_path], shape=(5, 5))
    expected = np.zeros((5, 5), int)
    for x, y in cells:
        expected[y, x] += 1
    assert np.array_equal(cov.visits, expected)
    assert cov.visits.sum() == len(cells) and cov.cells_visited == int((expected > 0).sum()) > 1
    for name, grid in cov.interactions.items():
        at = np.zeros((5, 5), int)
        for (x, y), flags in zip(cells, events):
            at[y, x] += int(flags[name])
        assert np.array_equal(grid, at), name
    assert cov.interactions["picked_up"].sum() == sum(e["picked_up"] for e in events)
    # Two seeds of one method add up.
    assert np.array_equal(coverage([tmp_path, tmp_path], shape=(5, 5)).visits, 2 * expected)


def test_coverage_map_draws_methods_side_by_side(tmp_path):
    _random_play(tmp_path / "a", seed=0)
    _random_play(tmp_path / "b", steps=100, seed=1)
    cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5"])
    background = map_image(cfg)
    assert background.shape == (5 * TILE_PX, 5 * TILE_PX, 3)
    out = plot_coverage({"a": [tmp_path / "a"], "b": [tmp_path / "b"]}, cfg, tmp_path / "coverage.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_minihack_map_shows_the_level_layout():
    pytest.importorskip("nle")
    cfg = load_config("debug", ["env.id=minihack:KeyRoom-S15"])
    image = map_image(cfg, tile=4)
    env = make_env("minihack:KeyRoom-S15")
    env.reset(seed=cfg.env.seed)
    level = env.level
    env.close()
    assert image.shape == (level.walls.shape[0] * 4, level.walls.shape[1] * 4, 3)
    wall_y, wall_x = np.argwhere(level.walls)[0]
    key_x, key_y = level.key
    assert tuple(image[wall_y * 4, wall_x * 4]) != tuple(image[key_y * 4, key_x * 4])
    assert tuple(image[level.exit[1] * 4, level.exit[0] * 4]) != tuple(image[wall_y * 4, wall_x * 4])
