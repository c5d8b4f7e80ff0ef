"""Pokemon Red wrapper: the missing-ROM error, a self-assembled test ROM, RAM readers on synthetic memory."""

import warnings

import numpy as np
import pytest

pytest.importorskip("pyboy")

from gb_test_rom import BUTTON_BITS, FRAMES, LAST_PRESSED, PRESSED_FRAMES, build_rom  # noqa: E402
from sensei.envs import list_envs  # noqa: E402
from sensei.envs import pokemon as pk  # noqa: E402
from sensei.envs.base import check_contract, make_env, resize  # noqa: E402
from sensei.errors import EnvError  # noqa: E402


@pytest.fixture(scope="module")
def rom(tmp_path_factory):
    path = tmp_path_factory.mktemp("rom") / "test.gb"
    path.write_bytes(build_rom())
    return path


def _env(rom, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # not Pokemon Red's SHA-1, no start state
        return make_env("pokemon:red", rom=str(rom), **kwargs)


def _frames(env):
    mem = env.pyboy.memory
    return mem[FRAMES] | mem[FRAMES + 1] << 8


def test_missing_rom_says_what_to_provide(monkeypatch, tmp_path):
    monkeypatch.delenv(pk.ROM_ENV, raising=False)
    with pytest.raises(EnvError, match=r"cannot ship with sensei.*SENSEI_POKEMON_ROM=.*env\.kwargs\.rom"):
        make_env("pokemon:red")
    info = {i.family: i for i in list_envs()}["pokemon"]
    assert not info.available and "SENSEI_POKEMON_ROM" in info.missing[0]
    assert info.ids == ("pokemon:red",)
    monkeypatch.setenv(pk.ROM_ENV, str(tmp_path / "none.gb"))
    with pytest.raises(EnvError, match="does not exist"):
        make_env("pokemon:red")
    assert "is not a file" in pk.missing_setup()[0]


def test_rom_sha1_mismatch_warns(rom):
    with pytest.warns(UserWarning, match=f"not Pokemon Red .UE..s {pk.RED_SHA1}"):
        env = pk.PokemonRedEnv(rom=rom, state=None)
    env.close()


def test_buttons_frame_skip_and_pixels(rom):
    env = _env(rom, max_steps=50, frame_scale=2)
    try:
        obs, info = env.reset(seed=0)
        check_contract(env, obs, info)
        assert info["frames"]["main"].shape == (288, 320, 3)
        assert (info["frames"]["main"] == 255).all()  # no button yet: all white
        mem = env.pyboy.memory
        env.step(0)  # the power-on state runs PyBoy's boot ROM first (~70 frames): presses there are lost
        shades = {}
        for action, button in enumerate(pk.ACTIONS):
            frames, pressed = _frames(env), mem[PRESSED_FRAMES]
            obs, reward, terminated, truncated, info = env.step(action)
            check_contract(env, obs, info)
            assert mem[LAST_PRESSED] == BUTTON_BITS[button]
            assert _frames(env) - frames == 96 and mem[PRESSED_FRAMES] - pressed == 8
            frame = info["frames"]["main"]
            np.testing.assert_array_equal(obs["image"], resize(frame[::2, ::2], 64))
            assert len(np.unique(frame.reshape(-1, 3), axis=0)) == 1
            shades[button] = int(frame[0, 0, 0])
        # BGP colour 0 follows the A/B bits: white, light grey (A), dark grey (B).
        assert shades["left"] == 255 and shades["a"] < 255 and shades["b"] < shades["a"]
        assert not terminated and not truncated
        env.reset()
        assert mem[LAST_PRESSED] == 0 and _frames(env) < 96  # back at the start state
    finally:
        env.close()


def test_episode_length_schedule(rom):
    assert [pk.episode_length(n) for n in (0, 24_999, 25_000, 50_000, 74_999, 75_000, 10**6)] == [
        1000, 1000, 2000, 4000, 4000, 8000, 8000]
    env = _env(rom, length_schedule=((0, 3), (5, 4)))
    try:
        lengths = []
        for _ in range(3):
            env.reset()
            steps = 1
            while not env.step(4)[3]:
                steps += 1
            lengths.append(steps)
        assert lengths == [3, 3, 4] and env.total_steps == 10
    finally:
        env.close()




def test_ram_readers_on_synthetic_memory():
    mem = bytearray(0x10000)
    mem[pk.MAP_ID], mem[pk.PLAYER_X], mem[pk.PLAYER_Y] = 0x33, 7, 9
    mem[pk.PARTY_COUNT] = 2
    mem[pk.PARTY_LEVELS[0]], mem[pk.PARTY_LEVELS[1]], mem[pk.PARTY_LEVELS[2]] = 6, 12, 99  # 3rd: not in party
    mem[pk.PARTY_HP[0]:pk.PARTY_HP[0] + 2] = (300).to_bytes(2, "big")
    mem[pk.PARTY_MAX_HP[0]:pk.PARTY_MAX_HP[0] + 2] = (400).to_bytes(2, "big")
    mem[pk.PARTY_HP[1] + 1], mem[pk.PARTY_MAX_HP[1] + 1] = 0, 100
    mem[pk.BADGES] = 0b101
    mem[pk.POKEDEX_OWNED[0]], mem[pk.POKEDEX_OWNED[5]] = 0b1, 0b1100_0000
    assert pk.position(mem) == (0x33, 7, 9) and pk.path_segment(0x33) == 6
    assert pk.path_segment(0x28) == 0 and pk.path_segment(0x36) == 9 and pk.path_segment(0x3A) == -1
    assert pk.party_size(mem) == 2 and pk.party_levels(mem) == [6, 12]
    assert pk.hp_fraction(mem) == pytest.approx(300 / 500)
    assert pk.badges(mem) == 2 and pk.caught(mem) == 3
    assert not pk.in_battle(mem) and pk.opponent_level(mem) == 0
    mem[pk.BATTLE_TYPE], mem[pk.OPPONENT_LEVELS[1]] = 1, 14
    assert pk.in_battle(mem) and pk.opponent_level(mem) == 14
    assert pk.level_score(10) == 10.0 and pk.level_score(23) == 17.0
    assert pk.hp_fraction(bytearray(0x10000)) == 0.0


def test_event_rewards_from_ram(rom):
    """Events written into the test ROM's RAM (it never touches $D000+) give the PokeGym-style parts."""
    env = _env(rom)
    try:
        mem = env.pyboy.memory
        mem[pk.PARTY_COUNT], mem[pk.PARTY_LEVELS[0]] = 1, 6
        mem[pk.PARTY_HP[0] + 1], mem[pk.PARTY_MAX_HP[0] + 1] = 10, 20
        _, info = env.reset()
        assert info["oracle"]["party_size"] == 0  # the start state has an empty party
        mem[pk.PARTY_COUNT], mem[pk.PARTY_LEVELS[0]] = 1, 6
        mem[pk.PARTY_HP[0] + 1], mem[pk.PARTY_MAX_HP[0] + 1] = 10, 20
        _, reward, _, _, info = env.step(0)
        assert info["task_rewards"]["level"] == 6.0 and info["interactions"]["level_up"]
        mem[pk.PARTY_LEVELS[0]], mem[pk.MAP_ID] = 7, 0x0C  # a level up and Route 1
        _, reward, _, _, info = env.step(0)
        parts = info["task_rewards"]
        assert parts["level"] == 1.0 and parts["tiles"] == pytest.approx(0.1)
        assert info["interactions"]["new_map"] and info["oracle"]["segment"] == 2.0
        assert reward == pytest.approx(sum(parts.values()))
        mem[pk.PARTY_HP[0] + 1] = 20  # healed to full
        _, _, _, _, info = env.step(0)
        assert info["interactions"]["healed"] and info["task_rewards"]["heal"] == pytest.approx(0.5)
        mem[pk.PARTY_HP[0] + 1] = 0  # a black-out
        _, _, _, _, info = env.step(0)
        assert info["interactions"]["blackout"] and info["task_rewards"]["blackout"] == pytest.approx(-0.1)
        mem[pk.BADGES], mem[pk.POKEDEX_OWNED[0]] = 1, 1
        _, _, _, _, info = env.step(0)
        assert info["task_rewards"]["badges"] == 5.0 and info["task_rewards"]["caught"] == 1.0
        assert info["interactions"]["badge"] and info["interactions"]["caught"]
        assert info["oracle"]["max_segment"] == 2.0 and info["oracle"]["maps_visited"] == 2.0
    finally:
        env.close()


def test_start_state_script(rom, tmp_path):
    state = pk.record_start_state(rom, tmp_path / "start.state", window="null", max_frames=200)
    env = _env(rom, state=str(state))
    try:
        env.reset()
        assert _frames(env) > 100  # the recorded state is ~200 frames after power-on
    finally:
        env.close()


def test_env_check_and_envs_with_a_rom(rom, monkeypatch, capsys):
    from sensei.cli import main

    monkeypatch.setenv(pk.ROM_ENV, str(rom))
    monkeypatch.setenv("COLUMNS", "200")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["env-check", "pokemon:red", "--steps", "5"]) == 0
    out = capsys.readouterr().out
    assert "steps/s" in out and "battle_started" in out
    assert {i.family: i for i in list_envs()}["pokemon"].available
