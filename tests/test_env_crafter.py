"""Crafter family: contract, achievements as interactions (scripted over the privileged world), oracle."""

from collections import deque

import numpy as np
import pytest

pytest.importorskip("crafter")

from sensei.envs import crafter as cr  # noqa: E402
from sensei.envs.base import check_contract, make_env  # noqa: E402
from sensei.errors import EnvError  # noqa: E402

MOVES = {(-1, 0): "move_left", (1, 0): "move_right", (0, -1): "move_up", (0, 1): "move_down"}
ACTION = {name: i for i, name in enumerate(cr.ACTION_NAMES)}


def next_action_towards_tree(crafter_env) -> int:
    """BFS over free grass/sand/path cells to a tree; the first move, or ``do`` when facing one."""
    world, player = crafter_env._world, crafter_env._player
    start = tuple(int(c) for c in player.pos)
    front = (start[0] + player.facing[0], start[1] + player.facing[1])
    if world[front][0] == "tree":
        return ACTION["do"]
    parents = {start: None}
    queue = deque([start])
    while queue:
        pos = queue.popleft()
        for step, move in MOVES.items():
            nxt = (pos[0] + step[0], pos[1] + step[1])
            material, obj = world[nxt]
            if material == "tree":  # walking into it from ``pos`` turns the player to face it
                while parents[pos] is not None:
                    pos, move = parents[pos]
                return ACTION[move]
            if nxt not in parents and obj is None and material in ("grass", "sand", "path"):
                parents[nxt] = (pos, move)
                queue.append(nxt)
    raise AssertionError("no reachable tree")


def test_scripted_wood_table_pickaxe_fire_achievements():
    env = make_env("crafter:noreward")
    obs, info = env.reset(seed=3)
    check_contract(env, obs, info)
    start_score = info["oracle_score"]
    fired_at, score_at = {}, {}
    plan = []

    def step(action):
        obs, reward, terminated, truncated, info = env.step(action)
        check_contract(env, obs, info)
        assert reward == 0.0 and not terminated
        for name, fired in info["interactions"].items():
            if fired:
                fired_at.setdefault(name, []).append(len(plan))
                score_at.setdefault(name, info["oracle_score"])
        plan.append(action)
        return info

    while env.crafter_env._player.inventory["wood"] < 3:
        step(next_action_towards_tree(env.crafter_env))
        assert len(plan) < 300, "did not collect wood"
    table_info = step(ACTION["place_table"])
    pickaxe_info = step(ACTION["make_wood_pickaxe"])

    assert len(fired_at["collect_wood"]) == 3
    assert fired_at["place_table"] == [len(plan) - 2]
    assert fired_at["make_wood_pickaxe"] == [len(plan) - 1]
    assert table_info["oracle"]["achievement_depth"] == cr.ACHIEVEMENT_DEPTH["place_table"]
    assert pickaxe_info["oracle"]["tool_tier"] == 1.0 and pickaxe_info["oracle"]["wood_pickaxe"] == 1.0
    assert pickaxe_info["oracle"]["achievements_unlocked"] == 3.0
    assert start_score < score_at["collect_wood"] < score_at["place_table"] < score_at["make_wood_pickaxe"]


def test_both_ids_keep_the_contract_and_truncate():
    for name in cr.NAMES:
        env = make_env(f"crafter:{name}", max_steps=20)
        obs, info = env.reset(seed=0)
        check_contract(env, obs, info)
        assert info["frames"]["main"].shape == (144, 144, 3)
        assert obs["image"].std() > 0 and info["frames"]["main"].std() > 0
        truncated = [env.step(env.action_space.sample())[3] for _ in range(20)]
        assert truncated == [False] * 19 + [True]


def test_reset_seed_reproduces_the_world():
    env = make_env("crafter:reward")
    first, _ = env.reset(seed=11)
    for _ in range(5):
        env.step(env.action_space.sample())
    again, _ = env.reset(seed=11)
    np.testing.assert_array_equal(first["image"], again["image"])


def test_depths_cover_every_achievement():
    assert set(cr.ACHIEVEMENT_DEPTH) == set(cr.INTERACTIONS) and len(cr.INTERACTIONS) == 22


def test_unknown_crafter_name():
    with pytest.raises(EnvError, match="crafter:reward"):
        make_env("crafter:rewards")
