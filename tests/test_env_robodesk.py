"""Robodesk: contract, cameras, physics-state re-rendering, scripted button push and drawer pull."""

import numpy as np
import pytest

pytest.importorskip("robodesk")
pytest.importorskip("dm_control")

from sensei.envs import robodesk as rd  # noqa: E402
from sensei.envs.base import check_contract, make_env, resize  # noqa: E402
from sensei.errors import EnvError  # noqa: E402


@pytest.fixture(scope="module")
def desk():
    """Both cameras at 64 px: the tests' frames are cheap to render."""
    env = make_env("robodesk:desk", frame_size=64)
    yield env
    env.close()


def _goto(env, target, grip=1.0, steps=60, tol=0.01):
    """Drive the end effector towards ``target``; yields each step's info."""
    named = env.physics.named.data
    for _ in range(steps):
        delta = np.asarray(target) - named.site_xpos["end_effector"]
        if np.linalg.norm(delta) < tol:
            return
        action = np.zeros(5, np.float32)
        action[:3] = np.clip(delta / 0.02, -1, 1)
        action[4] = grip
        yield env.step(action)[4]


def test_contract_frames_state_and_tasks(desk):
    obs, info = desk.reset(seed=3)
    check_contract(desk, obs, info)
    assert desk.frame_names == ("right", "left") and desk.action_space.shape == (5,)
    assert not any(info["interactions"].values())
    assert set(info["task_rewards"]) == set(rd.TASKS) and len(rd.TASKS) == 20
    assert info["state"].shape == (73,) and info["state"].dtype == np.float64
    rng = np.random.default_rng(0)
    for _ in range(8):
        obs, reward, terminated, truncated, info = desk.step(rng.uniform(-1, 1, 5))
        check_contract(desk, obs, info)
        assert reward == 0.0 and not terminated and not truncated
        np.testing.assert_array_equal(obs["image"], resize(info["frames"]["right"], 64))
    assert not np.array_equal(info["frames"]["right"], info["frames"]["left"])


def test_native_annotation_frames_and_truncation():
    env = make_env("robodesk:open_drawer", max_steps=2, views=("right",))
    try:
        obs, info = env.reset(seed=0)
        assert info["frames"]["right"].shape == (224, 224, 3)
        np.testing.assert_array_equal(obs["image"], resize(info["frames"]["right"], 64))
        assert [env.step(np.zeros(5))[3] for _ in range(2)] == [False, True]
        # Original look: the package's shadows and multisampling are kept.
        original = rd.RobodeskEnv(quality="original", views=("right",))
        assert original.physics.model.light_castshadow.all() and original.physics.model.vis.quality.offsamples == 4
        assert not env.physics.model.light_castshadow.any() and env.physics.model.vis.quality.offsamples == 0
        original.close()
    finally:
        env.close()


def test_same_seed_same_episode_and_state_rerenders(desk):
    def rollout(seed):
        _, info = desk.reset(seed=seed)
        infos = [info] + [desk.step(a)[4] for a in np.full((3, 5), 0.5)]
        return infos

    a, b = rollout(5), rollout(5)
    for info_a, info_b in zip(a, b):
        np.testing.assert_array_equal(info_a["state"], info_b["state"])
        np.testing.assert_array_equal(info_a["frames"]["left"], info_b["frames"]["left"])
    assert not np.array_equal(rollout(6)[0]["state"], a[0]["state"])
    # A stored physics state re-renders to the very frame of that step, from either camera.
    for view in ("right", "left"):
        np.testing.assert_array_equal(desk.render_state(a[2]["state"], view), a[2]["frames"][view])


def test_resting_scene_fires_nothing(desk):
    desk.reset(seed=2)
    for _ in range(3):
        desk.step(np.zeros(5))  # the gripper settles to its mid position
    for _ in range(4):
        info = desk.step(np.zeros(5))[4]
        assert not any(info["interactions"].values()), info["interactions"]
        assert info["oracle"]["in_motion"] == 0.0


def test_scripted_button_push(desk):
    _, info = desk.reset(seed=1)
    assert info["oracle_score"] == 0.0 and info["task_rewards"]["push_green"] == 0.0
    button = desk.physics.named.data.xpos["green_button"].copy()
    for _ in _goto(desk, button + [0, 0, 0.06]):
        pass
    steps = list(_goto(desk, button + [0, 0, -0.03], steps=25, tol=0.0))
    pressed = [i for i, step in enumerate(steps) if step["interactions"]["green_button"]]
    assert pressed, "the green button never moved"
    first = steps[pressed[0]]
    assert first["oracle"]["in_motion"] == 1.0 and first["oracle_score"] >= 1.0
    assert not first["interactions"]["red_button"] and not first["interactions"]["blue_button"]
    assert steps[-1]["task_rewards"]["push_green"] == 1.0
    assert steps[-1]["task_rewards"]["push_red"] == steps[-1]["task_rewards"]["push_blue"] == 0.0


def test_scripted_drawer_pull(desk):
    _, info = desk.reset(seed=0)
    start = info["oracle"]["drawer_pos"]
    handle = desk.physics.named.data.geom_xpos["drawer_handle"].copy()
    for _ in _goto(desk, handle, steps=40):
        pass
    for _ in _goto(desk, desk.physics.named.data.site_xpos["end_effector"].copy(), grip=-1, steps=8, tol=0.0):
        pass  # close the gripper on the handle
    before = desk.step(np.array([0, 0, 0, 0, -1.0]))[4]
    pull = list(_goto(desk, handle + [0, -0.25, 0], grip=-1, steps=30, tol=0.0))
    moved = [step for step in pull if step["interactions"]["drawer"]]
    assert len(moved) >= 5
    assert all(step["oracle"]["in_motion"] == 1.0 and step["oracle_score"] >= 1.0 for step in moved)
    assert pull[-1]["oracle"]["drawer_pos"] < min(start, before["oracle"]["drawer_pos"]) - 0.02
    assert not any(step["interactions"]["slide"] for step in pull)


def test_oracle_counts_the_five_conditions():
    oracle = dict.fromkeys(rd.ORACLE_CONDITIONS, 0.0) | {"drawer_pos": -0.3, "ee_to_ball": 0.01}
    assert rd.oracle_score(oracle) == 0.0
    oracle.update(in_motion=1.0, drawer_open=1.0, stacked=1.0)
    assert rd.oracle_score(oracle) == 3.0


def test_bad_names_and_options():
    with pytest.raises(EnvError, match="open_drawer"):
        make_env("robodesk:open_drawr")
    with pytest.raises(EnvError, match="unknown Robodesk camera 'top'"):
        rd.make("desk", views=("top",))


def test_env_check_runs_robodesk(capsys, monkeypatch):
    from sensei.cli import main

    monkeypatch.setenv("COLUMNS", "200")
    assert main(["env-check", "robodesk:push_green", "--steps", "3"]) == 0
    out = capsys.readouterr().out
    assert "steps/s" in out and "green_button" in out
