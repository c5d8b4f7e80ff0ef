"""MiniHack KeyRoom-S15 and KeyChest: contract, rendering, rewards, and a scripted solver."""

import numpy as np
import pytest

pytest.importorskip("minihack")
pytest.importorskip("nle")

from sensei.envs import minihack  # noqa: E402
from sensei.envs.base import check_contract, make_env, resize  # noqa: E402
from sensei.envs.minihack import env as mh  # noqa: E402
from sensei.envs.minihack import levels, nethack  # noqa: E402
from sensei.errors import EnvError  # noqa: E402

MOVES = levels.MOVES


@pytest.fixture(scope="module")
def keychest():
    env = make_env("minihack:KeyChest")
    yield env
    env.close()


@pytest.fixture(scope="module")
def keyroom():
    env = make_env("minihack:KeyRoom-S15")
    yield env
    env.close()


def _env(request, name):
    return request.getfixturevalue({"KeyChest": "keychest", "KeyRoom-S15": "keyroom"}[name])


@pytest.mark.parametrize("name", minihack.NAMES)
def test_contract_frames_and_image(request, name):
    env = _env(request, name)
    obs, info = env.reset(seed=3)
    check_contract(env, obs, info)
    assert not any(info["interactions"].values())
    rng = np.random.default_rng(0)
    for _ in range(25):
        previous = env._glyphs.copy()
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        check_contract(env, obs, info)
        frame = info["frames"]["main"]
        assert frame.shape == (mh.FRAME_PX, mh.FRAME_PX, 3) and frame.std() > 0
        np.testing.assert_array_equal(obs["image"], resize(frame, 64))
        assert obs["vector"].shape == (1,) and obs["vector"][0] == float(env.has_key)
        if not terminated:
            # The paper's rule: -0.01 exactly when the action left the screen unchanged.
            assert reward == (mh.STILL_PENALTY if np.array_equal(env._glyphs, previous) else 0.0)
        if terminated or truncated:
            break


@pytest.mark.parametrize("name", minihack.NAMES)
def test_tourist_and_stairs_drawn_as_floor(request, name):
    env = _env(request, name)
    env.reset(seed=5)
    tiles = nethack.tile_table()
    frame = env.render()
    centre = frame[2 * nethack.TILE_PX:3 * nethack.TILE_PX, 2 * nethack.TILE_PX:3 * nethack.TILE_PX]
    np.testing.assert_array_equal(centre, tiles[nethack.TOURIST_GLYPH])
    start = env.level.start
    for action, (dx, dy) in enumerate(MOVES[:4]):  # noqa: B007 - the free one is stepped after the loop
        free = not env.level.walls[start[1] + dy, start[0] + dx]
        if free and (start[0] + dx, start[1] + dy) not in env.level.doors:
            break
    env.step(action)
    assert env.agent_pos() != start
    # NetHack still draws the entrance staircase there; the frame shows floor.
    assert env._glyph_at(start) == nethack.UPSTAIR_GLYPH
    view = env.view_glyphs
    assert nethack.UPSTAIR_GLYPH not in view
    assert view[mh.VIEW_RADIUS - dy, mh.VIEW_RADIUS - dx] == nethack.FLOOR_GLYPH
    np.testing.assert_array_equal(nethack.render_view(view), env.render())


def test_unknown_name_suggests_closest():
    with pytest.raises(EnvError, match="KeyChest"):
        minihack.make("KeyChst")
    with pytest.raises(EnvError, match="KeyRoom-S15"):
        make_env("minihack:KeyRoom-S51")
    with pytest.raises(EnvError, match="colour"):
        minihack.make("KeyChest", colour=1)


def test_same_seed_same_episode(keychest):
    def rollout(seed):
        keychest.reset(seed=seed)
        layout = (keychest.level.key, keychest.level.target, keychest.level.doors)
        frames = [keychest.step(a)[4]["frames"]["main"] for a in (0, 1, 2, 3, 1, 1, 2)]
        return layout, np.stack(frames)

    layout_a, frames_a = rollout(11)
    layout_b, frames_b = rollout(11)
    assert layout_a == layout_b
    np.testing.assert_array_equal(frames_a, frames_b)
    layouts = {rollout(seed)[0] for seed in range(12, 16)}
    assert len(layouts) > 1


def _step_towards(env, goal):
    """The move (action index) one step along a shortest path to ``goal``."""
    dist = levels.bfs_distances(env.level, goal, env.diagonal)
    x, y = env.agent_pos()
    for action, (dx, dy) in enumerate(MOVES[:env.num_moves]):
        nx, ny = x + dx, y + dy
        if dist[ny, nx] == dist[y, x] - 1:
            if dx and dy and ((x, y) in env.level.doors or (nx, ny) in env.level.doors):
                continue
            return action
    raise AssertionError(f"no move from {(x, y)} towards {goal}")


def _nearest_wall_side(level, pos):
    """The floor cell next to a wall closest to ``pos`` (path length, doors avoided)."""
    dist = levels.bfs_distances(level, pos, diagonal=False)
    height, width = level.walls.shape
    candidates = [(dist[y, x], (x, y)) for y in range(1, height - 1) for x in range(1, width - 1)
                  if not level.walls[y, x] and (x, y) not in level.doors
                  and any(level.walls[y + dy, x + dx] for dx, dy in MOVES[:4])]
    return min(candidates)[1]


def _solve(env, seed, policy, limit=400):
    """Run ``policy(env, info) -> action`` to the end: per step the interactions, reward, score."""
    _, info = env.reset(seed=seed)
    steps = [dict(info["interactions"], reward=0.0, score=info["oracle_score"], done=False)]
    for _ in range(limit):
        _, reward, terminated, truncated, info = env.step(policy(env, info))
        steps.append(dict(info["interactions"], reward=reward, score=info["oracle_score"],
                          done=terminated, truncated=truncated))
        if terminated or truncated:
            return steps
    raise AssertionError(f"solver did not finish in {limit} steps")


def _first(steps, name):
    hits = [t for t, step in enumerate(steps) if step[name]]
    assert hits, f"{name} never fired"
    return hits[0]


def keychest_policy(env, info):
    """BFS over the privileged map: to the key, next to the chest, OPEN."""
    level, (x, y) = env.level, env.agent_pos()
    if not info["oracle"]["has_key"]:
        return _step_towards(env, level.key)
    if abs(level.target[0] - x) + abs(level.target[1] - y) <= 1:
        return mh.KEYCHEST_ACTIONS.index("OPEN")
    return _step_towards(env, level.target)


def keyroom_policy(env, info):
    """BFS over the privileged map: to the key, in front of the door, APPLY, to the exit."""
    level, (x, y) = env.level, env.agent_pos()
    if not info["oracle"]["has_key"]:
        return _step_towards(env, level.key)
    if not info["oracle"]["door_open"]:
        if abs(level.target[0] - x) + abs(level.target[1] - y) == 1:
            return mh.KEYROOM_ACTIONS.index("APPLY")
        return _step_towards(env, level.target)
    return _step_towards(env, level.exit)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scripted_solver_opens_chest(keychest, seed):
    steps = _solve(keychest, seed, keychest_policy)
    picked, at_chest, opened = (_first(steps, n) for n in mh.KEYCHEST_INTERACTIONS)
    assert 0 < picked < at_chest < opened == len(steps) - 1
    assert sum(step["key_picked_up"] for step in steps) == 1
    assert steps[-1]["reward"] == 1.0 and steps[-1]["done"] and not steps[-1]["truncated"]
    assert not any(step["done"] for step in steps[:-1])
    start = steps[0]["score"]
    assert steps[picked]["score"] > start
    assert steps[at_chest]["score"] > steps[picked]["score"]
    assert steps[opened]["score"] > steps[at_chest]["score"]


@pytest.mark.parametrize("seed", [0, 1])
def test_scripted_solver_reaches_keyroom_exit(keyroom, seed):
    steps = _solve(keyroom, seed, keyroom_policy)
    picked, at_door, opened, exited = (_first(steps, n) for n in mh.KEYROOM_INTERACTIONS)
    assert 0 < picked < at_door < opened < exited == len(steps) - 1
    assert steps[-1]["reward"] == 1.0 and steps[-1]["done"] and not steps[-1]["truncated"]
    assert not any(step["done"] for step in steps[:-1])
    start = steps[0]["score"]
    assert start < steps[picked]["score"] < steps[at_door]["score"] < steps[opened]["score"]
    assert steps[exited]["score"] > steps[opened]["score"]


def test_oracle_features_follow_the_agent(keychest):
    _, info = keychest.reset(seed=4)
    oracle = info["oracle"]
    assert (oracle["agent_x"], oracle["agent_y"]) == keychest.level.start
    dist = levels.bfs_distances(keychest.level, keychest.level.key, diagonal=False)
    assert oracle["dist_to_key"] == dist[keychest.level.start[1], keychest.level.start[0]] > 0
    while not keychest.has_key:
        _, _, _, _, info = keychest.step(keychest_policy(keychest, info))
        assert info["oracle"]["dist_to_key"] == (0.0 if keychest.has_key else dist[
            keychest.agent_pos()[1], keychest.agent_pos()[0]])
    assert info["oracle"]["has_key"] == 1.0 and info["interactions"]["key_picked_up"]


def test_truncates_at_max_steps_for_idle_policy():
    env = minihack.make("KeyChest", max_steps=5)
    env.reset(seed=0)
    open_action = mh.KEYCHEST_ACTIONS.index("OPEN")  # without the key: does nothing
    results = [env.step(open_action) for _ in range(5)]
    env.close()
    assert [r[3] for r in results] == [False] * 4 + [True]
    assert not any(r[2] for r in results)
    assert all(r[1] == mh.STILL_PENALTY for r in results)


@pytest.mark.parametrize("name", minihack.NAMES)
def test_bumping_into_a_wall_costs(request, name):
    env = _env(request, name)
    env.reset(seed=7)
    for _ in range(20):  # walk towards the start's nearest wall until it is next to the agent
        x, y = env.agent_pos()
        bumps = [a for a, (dx, dy) in enumerate(MOVES[:4]) if env.level.walls[y + dy, x + dx]]
        if bumps:
            break
        env.step(_step_towards(env, _nearest_wall_side(env.level, (x, y))))
    assert bumps, "never got next to a wall"
    _, reward, terminated, truncated, info = env.step(bumps[0])
    assert env.agent_pos() == (x, y)
    assert reward == mh.STILL_PENALTY and not terminated and not truncated
