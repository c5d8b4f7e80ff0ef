"""The env registry, its errors, and the vector env (in-process and in subprocesses)."""

import dataclasses

import numpy as np
import pytest

from sensei.cli import main
from sensei.envs import base
from sensei.envs.base import env_factory, make_env
from sensei.envs.vector import VectorEnv, stack_obs
from sensei.errors import EnvError


@pytest.fixture
def crafter_missing(monkeypatch):
    family = dataclasses.replace(base.FAMILIES["crafter"], requires=("no_such_package_for_sensei",))
    monkeypatch.setitem(base.FAMILIES, "crafter", family)


def test_missing_extra_names_the_pip_command(crafter_missing, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(EnvError, match=r"needs no_such_package_for_sensei: pip install 'sensei\[crafter\]'"):
        make_env("crafter:reward")
    assert main(["env-check", "crafter:reward", "--steps", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'sensei[crafter]'" in err[0]
    assert main(["envs"]) == 0
    assert "missing: pip install 'sensei[crafter]'" in capsys.readouterr().out


@pytest.mark.parametrize("env_id, message", [
    ("DoorKey-5x5", "must look like family:name"),
    ("minigird:DoorKey-5x5", "did you mean 'minigrid'"),
])
def test_bad_ids(env_id, message):
    with pytest.raises(EnvError, match=message):
        make_env(env_id)


def test_subprocess_vector_env_matches_in_process(tmp_path):
    pytest.importorskip("minigrid")
    factories = [env_factory("minigrid:DoorKey-5x5", max_steps=20) for _ in range(2)]
    serial, parallel = VectorEnv(factories, parallel=False), VectorEnv(factories, parallel=True)
    try:
        assert parallel.parallel and parallel.interaction_names == serial.interaction_names
        for vec in (serial, parallel):
            vec.obs = [vec.reset_one(i, seed=7 + i)[0] for i in range(2)]
        rng = np.random.default_rng(0)
        for _ in range(25):
            actions = [int(a) for a in rng.integers(0, serial.action_space.n, 2)]
            a, b = serial.step(actions), parallel.step(actions)
            for (obs_a, r_a, term_a, trunc_a, info_a), (obs_b, r_b, term_b, trunc_b, info_b) in zip(a, b):
                np.testing.assert_array_equal(obs_a["image"], obs_b["image"])
                assert (r_a, term_a, trunc_a) == (r_b, term_b, trunc_b)
                assert info_a["interactions"] == info_b["interactions"]
            for i, result in enumerate(a):
                if result[2] or result[3]:
                    serial.reset_one(i, seed=i)
                    parallel.reset_one(i, seed=i)
        stacked = stack_obs([r[0] for r in a])
        assert stacked["image"].shape == (2, 64, 64, 3)
    finally:
        serial.close()
        parallel.close()


def test_public_api_lists_families(crafter_missing, monkeypatch):
    from sensei.envs import ContractEnv, list_envs
    from sensei.envs import env_factory as factory
    from sensei.envs import make_env as make

    assert factory is env_factory and make is make_env
    infos = {info.family: info for info in list_envs()}
    assert set(infos) == set(base.FAMILIES)
    assert not infos["crafter"].available
    assert infos["crafter"].missing == ("pip install 'sensei[crafter]' (no_such_package_for_sensei)",)
    gym_family = infos["gym"]
    assert gym_family.available and gym_family.missing == ()
    if infos["minigrid"].available:
        assert "minigrid:DoorKey-5x5" in infos["minigrid"].ids
        assert isinstance(make(infos["minigrid"].ids[0]), ContractEnv)
    # A family whose module defers its heavy imports still lists its ids when the extra is absent.
    family = dataclasses.replace(base.FAMILIES["minihack"], requires=("no_such_package_for_sensei",))
    monkeypatch.setitem(base.FAMILIES, "minihack", family)
    minihack = {info.family: info for info in list_envs()}["minihack"]
    assert minihack.ids == ("minihack:KeyRoom-S15", "minihack:KeyChest") and not minihack.available
