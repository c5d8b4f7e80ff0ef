"""MiniGrid family: contract, a scripted BFS solver checking the interaction flags, oracle, truncation."""

from collections import deque

import numpy as np
import pytest

pytest.importorskip("minigrid")

from minigrid.core.constants import DIR_TO_VEC  # noqa: E402
from minigrid.core.world_object import Box, Door, Goal, Key  # noqa: E402

from sensei.envs import minigrid as mg  # noqa: E402
from sensei.envs.base import check_contract, make_env  # noqa: E402
from sensei.errors import EnvError  # noqa: E402

LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE = range(6)


def _front(x, y, direction):
    dx, dy = DIR_TO_VEC[direction]
    return int(x + dx), int(y + dy)


def plan(grid_env, done) -> list[int]:
    """Shortest left/right/forward sequence over the privileged grid to a state where ``done(x, y, dir)``."""
    x, y = (int(c) for c in grid_env.agent_pos)
    start = (x, y, int(grid_env.agent_dir))
    parents = {start: None}
    queue = deque([start])
    while queue:
        state = queue.popleft()
        if done(*state):
            actions = []
            while parents[state] is not None:
                state, action = parents[state]
                actions.append(action)
            return actions[::-1]
        x, y, d = state
        fx, fy = _front(x, y, d)
        cell = grid_env.grid.get(fx, fy)
        moves = [(LEFT, (x, y, (d - 1) % 4)), (RIGHT, (x, y, (d + 1) % 4))]
        if cell is None or (cell.can_overlap() and cell.type != "lava"):
            moves.append((FORWARD, (fx, fy, d)))
        for action, nxt in moves:
            if nxt not in parents:
                parents[nxt] = (state, action)
                queue.append(nxt)
    raise AssertionError("no path")


def find(grid_env, kind):
    for x in range(grid_env.width):
        for y in range(grid_env.height):
            if isinstance(grid_env.grid.get(x, y), kind):
                return x, y
    raise AssertionError(f"no {kind.__name__} in the grid")


def facing(pos):
    return lambda x, y, d: _front(x, y, d) == pos


class Recorder:
    """Steps an env and remembers, per interaction, the first step index it fired and the scores."""

    def __init__(self, env, seed):
        self.env = env
        obs, info = env.reset(seed=seed)
        check_contract(env, obs, info)
        self.start_score = info["oracle_score"]
        self.first = {}
        self.score_at = {}
        self.steps = 0
        self.last = None

    def run(self, actions):
        for action in actions:
            obs, reward, terminated, truncated, info = self.env.step(action)
            check_contract(self.env, obs, info)
            self.last = (obs, reward, terminated, truncated, info)
            for name, fired in info["interactions"].items():
                if fired and name not in self.first:
                    self.first[name] = self.steps
                    self.score_at[name] = info["oracle_score"]
            self.steps += 1
            assert not truncated
            if terminated:
                break


@pytest.mark.parametrize("name,seeds", [("DoorKey-5x5", (0, 1, 2)), ("DoorKey-8x8", (0, 3))])
def test_scripted_solver_fires_interactions_in_order(name, seeds):
    env = make_env(f"minigrid:{name}")
    for seed in seeds:
        rec = Recorder(env, seed)
        grid_env = env.grid_env
        rec.run(plan(grid_env, facing(find(grid_env, Key))) + [PICKUP])
        assert env.grid_env.carrying is not None
        door = find(grid_env, Door)
        rec.run(plan(grid_env, facing(door)) + [TOGGLE])
        goal = find(grid_env, Goal)
        rec.run(plan(grid_env, lambda x, y, d, goal=goal: (x, y) == goal))

        obs, reward, terminated, truncated, info = rec.last
        assert terminated and not truncated and reward > 0
        assert info["interactions"]["goal_reached"]
        first = rec.first
        assert set(first) >= {"picked_up", "at_door_with_key", "door_unlocked", "door_opened", "goal_reached"}
        assert "dropped" not in first and "box_opened" not in first
        assert first["picked_up"] <= first["at_door_with_key"] < first["door_unlocked"]
        assert first["door_unlocked"] == first["door_opened"] < first["goal_reached"]
        assert first["goal_reached"] == rec.steps - 1
        for key_state in ("picked_up", "at_door_with_key", "door_unlocked", "goal_reached"):
            assert rec.score_at[key_state] > rec.start_score, key_state
        assert obs["vector"][0] == 1.0  # still carrying the key


def test_drop_clears_the_carrying_flag():
    env = make_env("minigrid:DoorKey-5x5")
    rec = Recorder(env, 4)
    grid_env = env.grid_env
    rec.run(plan(grid_env, facing(find(grid_env, Key))) + [PICKUP])
    assert rec.last[0]["vector"][0] == 1.0
    rec.run(plan(grid_env, lambda x, y, d: grid_env.grid.get(*_front(x, y, d)) is None) + [DROP])
    obs, _, _, _, info = rec.last
    assert info["interactions"]["dropped"] and obs["vector"][0] == 0.0
    assert rec.first["dropped"] == rec.steps - 1


def test_toggling_a_box_opens_it_without_picking_it_up():
    env = make_env("minigrid:ObstructedMaze-1Dlh")
    rec = Recorder(env, 0)
    grid_env = env.grid_env
    rec.run(plan(grid_env, facing(find(grid_env, Box))) + [TOGGLE])
    info = rec.last[4]
    assert info["interactions"]["box_opened"] and not info["interactions"]["picked_up"]
    assert info["oracle"]["interaction"] == 1.0


def test_every_listed_task_keeps_the_contract():
    for name in mg.NAMES:
        env = make_env(f"minigrid:{name}", seed=0)
        obs, info = env.reset(seed=0)
        check_contract(env, obs, info)
        assert not any(info["interactions"].values())
        assert obs["image"].std() > 0 and info["frames"]["main"].std() > 0
        assert info["frames"]["main"].shape == (112, 112, 3)
        for _ in range(20):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            check_contract(env, obs, info)
            if terminated or truncated:
                obs, info = env.reset()
        assert env.action_names == ("left", "right", "forward", "pickup", "drop", "toggle")


def test_action_sets_follow_the_task():
    assert make_env("minigrid:GoToDoor-5x5").action_names[-1] == "done"
    assert make_env("minigrid:Dynamic-Obstacles-5x5").action_space.n == 3


def test_truncation_at_max_steps():
    env = make_env("minigrid:Empty-5x5", max_steps=5)
    env.reset(seed=0)
    flags = [env.step(LEFT)[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_same_seed_same_episode():
    env_a, env_b = make_env("minigrid:KeyCorridorS3R1"), make_env("minigrid:KeyCorridorS3R1")
    obs_a, _ = env_a.reset(seed=7)
    obs_b, _ = env_b.reset(seed=7)
    np.testing.assert_array_equal(obs_a["image"], obs_b["image"])
    for action in (FORWARD, LEFT, FORWARD, TOGGLE):
        np.testing.assert_array_equal(env_a.step(action)[0]["image"], env_b.step(action)[0]["image"])


def test_unknown_task_names_the_closest():
    with pytest.raises(EnvError, match="DoorKey-8x8"):
        make_env("minigrid:DoorKey-8x9")


def test_cells_the_agent_cannot_see_are_black():
    env = make_env("minigrid:KeyCorridorS3R1")
    _, info = env.reset(seed=0)
    _, visible = env.grid_env.gen_obs_grid()
    assert not visible.all(), "pick a seed where walls hide some cells"
    tiles = info["frames"]["main"].reshape(7, 16, 7, 16, 3)  # (row, y, col, x, rgb)
    brightest = tiles.max(axis=(1, 3, 4))  # (row, col)
    assert (brightest[~visible.T] == 0).all()
    assert (brightest[visible.T] > 0).any()
