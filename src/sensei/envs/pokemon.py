"""Pokemon Red through PyBoy 2.x (headless) under the sensei env contract: ``pokemon:red``.

The game
    Nintendo's ROM cannot ship with sensei: supply your own dump with ``SENSEI_POKEMON_ROM``
    (or ``--set env.kwargs.rom=PATH``). Its SHA-1 is checked against the Pokemon Red (UE)
    dump (:data:`RED_SHA1`) and a mismatch warns. Episodes start from a PyBoy save state,
    ``SENSEI_POKEMON_STATE`` (or ``env.kwargs.state``); the paper starts after delivering
    Oak's Parcel and receiving the Pokedex and Poke Balls. Make one by playing there yourself:
    ``python -m sensei.envs.pokemon ROM OUT.state`` opens a window, and closing it saves the
    state. Without a state an episode starts at power-on (a warning says so).

Actions and observations
    6 buttons (:data:`ACTIONS`: left, right, up, down, a, b). Each action holds its button
    for ``press_frames`` = 8 frames, then the game runs on to ``frame_skip`` = 96 frames
    (1.5 s of play) before the next one; only the last frame is rendered. ``image`` is the
    160x144 screen box-filtered to 64x64; the annotation frame ``main`` is the full screen
    (``frame_scale`` > 1 enlarges it by pixel repetition). RAM values are never in the
    observation: they are logged through ``info``.

Reward (PokeGym style; ``info["task_rewards"]`` holds each part of the step's reward)
    The step reward is the change of a weighted score of events (:data:`REWARD_WEIGHTS`):
    ``level`` (PokeGym's scaled highest summed party level: the sum up to 15, a quarter of
    each level beyond), ``caught`` (Pokemon owned in the Pokedex), ``opponent_level`` (the
    highest opponent level met), ``heal`` (party HP fraction healed), ``tiles`` (distinct
    map tiles stood on; weight 0.1 as in the paper, PokeGym's 0.01), ``badges`` and
    ``blackout`` (a penalty per party wipe).

Episode length
    The paper's schedule over environment steps (:data:`LENGTH_SCHEDULE`): 1k steps for the
    first 25k, 2k up to 50k, 4k up to 75k, 8k after. Each env copy counts its own steps, so
    with N copies the switches come at N times those totals (pass ``length_schedule`` to
    change it); ``max_steps`` fixes one length instead.

Metrics (``info["oracle"]``, read from RAM)
    ``map_id``, ``x``, ``y``; ``segment``: the map's index on the paper's path from Oak's Lab
    (0) to the Pewter Gym (9), -1 off it (:data:`PATH_SEGMENTS`); ``max_segment`` this
    episode; ``maps_visited`` (distinct maps this episode); ``party_size``, ``max_level``,
    ``level_sum``, ``badges``, ``caught``, ``hp_fraction``, ``in_battle``, ``tiles_seen``,
    ``blackouts``. The paper has no Pokemon oracle; ``oracle_score`` is a progress proxy:
    ``max_segment + badges * 5 + caught + level_sum / 10``.

Interactions
    ``new_map`` (entered a map not visited this episode), ``level_up``, ``caught``,
    ``battle_started``, ``healed``, ``badge``, ``blackout``: True on the step it happens.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from sensei.envs.base import AGENT_RES, ContractEnv, contract_info, resize
from sensei.errors import EnvError
from sensei.utils import atomic_write_bytes

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # pyboy announces which SDL2 binaries it found
    from pyboy import PyBoy

NAMES: tuple[str, ...] = ("red",)
ACTIONS: tuple[str, ...] = ("left", "right", "up", "down", "a", "b")
INTERACTIONS: tuple[str, ...] = ("new_map", "level_up", "caught", "battle_started", "healed", "badge",
                                 "blackout")
RED_SHA1 = "ea9bcae617fdf159b045185467ae58b2e4a48b9a"  # Pokemon Red (UE) [S][!]
ROM_ENV, STATE_ENV = "SENSEI_POKEMON_ROM", "SENSEI_POKEMON_STATE"
LENGTH_SCHEDULE: tuple[tuple[int, int], ...] = ((0, 1000), (25_000, 2000), (50_000, 4000), (75_000, 8000))
REWARD_WEIGHTS: dict[str, float] = {"level": 1.0, "caught": 1.0, "opponent_level": 0.5, "heal": 1.0,
                                    "tiles": 0.1, "badges": 5.0, "blackout": -0.1}

# Game RAM addresses (pret/pokered's WRAM map, as PokeGym reads them).
MAP_ID, PLAYER_Y, PLAYER_X = 0xD35E, 0xD361, 0xD362
PARTY_COUNT = 0xD163
PARTY_LEVELS = (0xD18C, 0xD1B8, 0xD1E4, 0xD210, 0xD23C, 0xD268)
PARTY_HP = (0xD16C, 0xD198, 0xD1C4, 0xD1F0, 0xD21C, 0xD248)  # big-endian 16-bit current HP
PARTY_MAX_HP = (0xD18D, 0xD1B9, 0xD1E5, 0xD211, 0xD23D, 0xD269)
OPPONENT_LEVELS = (0xD8C5, 0xD8F1, 0xD91D, 0xD949, 0xD975, 0xD9A1)
BATTLE_TYPE = 0xD057  # 0 no battle, 1 wild, 2 trainer
BADGES = 0xD356  # one bit per badge
POKEDEX_OWNED = range(0xD2F7, 0xD30A)  # 19 bytes, one bit per species

#: The paper's map segments from the game start to the first Gym: map id -> segment.
PATH_SEGMENTS: dict[int, int] = {
    0x28: 0,  # Oak's Lab
    0x00: 1,  # Pallet Town
    0x0C: 2,  # Route 1
    0x01: 3,  # Viridian City
    0x0D: 4,  # Route 2
    0x32: 5,  # Viridian Forest South Gate
    0x33: 6,  # Viridian Forest
    0x2F: 7,  # Viridian Forest North Gate
    0x02: 8,  # Pewter City
    0x36: 9,  # Pewter Gym
}


class Memory(Protocol):
    """Byte-addressed game memory: ``PyBoy.memory`` or, in tests, a ``bytearray``."""

    def __getitem__(self, address: int) -> int: ...


def _word(mem: Memory, address: int) -> int:
    return (mem[address] << 8) | mem[address + 1]


def position(mem: Memory) -> tuple[int, int, int]:
    """``(map_id, x, y)`` of the player."""
    return mem[MAP_ID], mem[PLAYER_X], mem[PLAYER_Y]


def party_size(mem: Memory) -> int:
    """Pokemon in the party (0..6)."""
    return min(mem[PARTY_COUNT], 6)


def party_levels(mem: Memory) -> list[int]:
    """The levels of the party's Pokemon."""
    return [mem[address] for address in PARTY_LEVELS[:party_size(mem)]]


def hp_fraction(mem: Memory) -> float:
    """The party's summed current HP over its summed maximum HP (0 when empty)."""
    n = party_size(mem)
    total = sum(_word(mem, a) for a in PARTY_MAX_HP[:n])
    return sum(_word(mem, a) for a in PARTY_HP[:n]) / total if total else 0.0


def badges(mem: Memory) -> int:
    """Gym badges earned."""
    return bin(mem[BADGES]).count("1")


def caught(mem: Memory) -> int:
    """Species owned in the Pokedex."""
    return sum(bin(mem[address]).count("1") for address in POKEDEX_OWNED)


def in_battle(mem: Memory) -> bool:
    """Whether a wild or trainer battle is on."""
    return mem[BATTLE_TYPE] != 0


def opponent_level(mem: Memory) -> int:
    """The highest level in the opponent's party during a battle, else 0."""
    return max(mem[address] for address in OPPONENT_LEVELS) if in_battle(mem) else 0


def path_segment(map_id: int) -> int:
    """The map's segment on the path to the first Gym (0..9), or -1 off it."""
    return PATH_SEGMENTS.get(map_id, -1)


def level_score(level_sum: int) -> float:
    """PokeGym's level reward: the summed level up to 15, a quarter of each level beyond."""
    return float(level_sum) if level_sum < 15 else 15.0 + (level_sum - 15) / 4


def episode_length(total_steps: int, schedule: Sequence[Sequence[int]] = LENGTH_SCHEDULE) -> int:
    """The episode length for an episode starting after ``total_steps`` steps of this env."""
    length = schedule[0][1]
    for start, steps in schedule:
        if total_steps >= start:
            length = steps
    return int(length)


def missing_setup() -> list[str]:
    """What a user must still provide before ``pokemon:red`` can be built (for ``sensei envs``)."""
    rom = os.environ.get(ROM_ENV)
    if not rom:
        return [f"a Pokemon Red ROM: set {ROM_ENV}=/path/to/pokemon_red.gb (Nintendo's game cannot ship "
                f"with sensei)"]
    if not Path(rom).is_file():
        return [f"{ROM_ENV}={rom} is not a file"]
    return []


def make(name: str, max_steps: int | None = None, **kwargs: Any) -> PokemonRedEnv:
    """Build ``pokemon:red``; ``kwargs`` go to :class:`PokemonRedEnv` (``rom``, ``state``, ...)."""
    if name not in NAMES:
        raise EnvError(f"unknown Pokemon game {name!r}: the family has pokemon:red")
    return PokemonRedEnv(max_steps=max_steps, **kwargs)


class PokemonRedEnv(ContractEnv):
    """Pokemon Red on a headless PyBoy: button presses in, screen out, RAM metrics in ``info``."""

    interaction_names = INTERACTIONS
    task_names = tuple(REWARD_WEIGHTS)
    frame_names = ("main",)
    action_names = ACTIONS

    def __init__(self, rom: str | os.PathLike | None = None, state: str | os.PathLike | None = None,
                 max_steps: int | None = None, length_schedule: Sequence[Sequence[int]] = LENGTH_SCHEDULE,
                 frame_skip: int = 96, press_frames: int = 8, frame_scale: int = 1,
                 check_sha1: bool = True):
        rom = rom or os.environ.get(ROM_ENV)
        if not rom:
            raise EnvError(f"pokemon:red needs your own Pokemon Red ROM, which cannot ship with sensei "
                           f"(it is Nintendo's): set {ROM_ENV}=/path/to/pokemon_red.gb or "
                           f"--set env.kwargs.rom=PATH")
        rom_path = Path(rom)
        if not rom_path.is_file():
            raise EnvError(f"Pokemon ROM {rom_path} does not exist: fix {ROM_ENV} or env.kwargs.rom")
        if not 1 <= press_frames < frame_skip or frame_scale < 1:
            raise EnvError(f"need 1 <= press_frames < frame_skip and frame_scale >= 1, got "
                           f"{press_frames}, {frame_skip}, {frame_scale}")
        if check_sha1:
            sha1 = hashlib.sha1(rom_path.read_bytes()).hexdigest()
            if sha1 != RED_SHA1:
                warnings.warn(f"{rom_path} has SHA-1 {sha1}, not Pokemon Red (UE)'s {RED_SHA1}: the RAM "
                              f"metrics and rewards assume that dump", stacklevel=2)
        state = state or os.environ.get(STATE_ENV)
        self.max_steps = max_steps
        self.length_schedule = tuple(tuple(entry) for entry in length_schedule)
        self.frame_skip, self.press_frames, self.frame_scale = frame_skip, press_frames, frame_scale
        self.pyboy = PyBoy(str(rom_path), window="null", sound_emulated=False)
        self.pyboy.set_emulation_speed(0)
        if state:
            self._start_state = Path(state).read_bytes()
        else:
            warnings.warn(f"no Pokemon start state ({STATE_ENV} or env.kwargs.state): episodes start at "
                          f"power-on; make one with `python -m sensei.envs.pokemon ROM OUT.state`",
                          stacklevel=2)
            buffer = io.BytesIO()
            self.pyboy.save_state(buffer)
            self._start_state = buffer.getvalue()
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (AGENT_RES, AGENT_RES, 3), np.uint8),
        })
        self.total_steps = 0  # over all episodes of this env: drives the length schedule
        self.episode_steps = 0
        self.episode_max_steps = 0

    # -- gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pyboy.load_state(io.BytesIO(self._start_state))
        self.pyboy.tick(1, True)
        self.episode_steps = 0
        self.episode_max_steps = self.max_steps or episode_length(self.total_steps, self.length_schedule)
        mem = self.pyboy.memory
        map_id, x, y = position(mem)
        self._tiles = {(map_id, x, y)}
        self._maps = {map_id}
        self._max_segment = path_segment(map_id)
        self._max_level_sum = sum(party_levels(mem))
        self._max_opponent = opponent_level(mem)
        self._healed = 0.0
        self._blackouts = 0
        self._last_hp, self._last_party = hp_fraction(mem), party_size(mem)
        self._last_battle, self._last_caught, self._last_badges = in_battle(mem), caught(mem), badges(mem)
        self._score = self._scores()
        return self._observe(dict.fromkeys(INTERACTIONS, False))

    def step(self, action):
        action = int(action)
        if not 0 <= action < len(ACTIONS):
            raise ValueError(f"action {action} is outside 0..{len(ACTIONS) - 1} ({', '.join(ACTIONS)})")
        button = ACTIONS[action]
        self.pyboy.button_press(button)
        self.pyboy.tick(self.press_frames, False)
        self.pyboy.button_release(button)
        self.pyboy.tick(self.frame_skip - self.press_frames - 1, False)
        self.pyboy.tick(1, True)
        self.episode_steps += 1
        self.total_steps += 1
        interactions = self._update()
        score = self._scores()
        parts = {name: score[name] - self._score[name] for name in REWARD_WEIGHTS}
        self._score = score
        obs, info = self._observe(interactions, parts)
        truncated = self.episode_steps >= self.episode_max_steps
        return obs, float(sum(parts.values())), False, truncated, info

    def render(self) -> np.ndarray:
        """The full screen (``frame_scale`` times 160x144)."""
        screen = np.ascontiguousarray(self.pyboy.screen.ndarray[:, :, :3])
        if self.frame_scale > 1:
            screen = screen.repeat(self.frame_scale, axis=0).repeat(self.frame_scale, axis=1)
        return screen

    def close(self) -> None:
        self.pyboy.stop(save=False)
        super().close()

    # -- state

    def _update(self) -> dict[str, bool]:
        """Track this step's events from RAM; returns the interactions."""
        mem = self.pyboy.memory
        map_id, x, y = position(mem)
        self._tiles.add((map_id, x, y))
        new_map = map_id not in self._maps
        self._maps.add(map_id)
        self._max_segment = max(self._max_segment, path_segment(map_id))
        level_sum = sum(party_levels(mem))
        level_up = level_sum > self._max_level_sum
        self._max_level_sum = max(self._max_level_sum, level_sum)
        self._max_opponent = max(self._max_opponent, opponent_level(mem))
        hp, party, battle = hp_fraction(mem), party_size(mem), in_battle(mem)
        healed = hp > self._last_hp and party == self._last_party and self._last_hp > 0
        if healed:
            self._healed += hp - self._last_hp
        blackout = hp <= 0 < self._last_hp and party > 0
        self._blackouts += int(blackout)
        owned, earned = caught(mem), badges(mem)
        interactions = {
            "new_map": new_map, "level_up": level_up, "caught": owned > self._last_caught,
            "battle_started": battle and not self._last_battle, "healed": healed,
            "badge": earned > self._last_badges, "blackout": blackout,
        }
        self._last_hp, self._last_party, self._last_battle = hp, party, battle
        self._last_caught, self._last_badges = owned, earned
        return interactions

    def _scores(self) -> dict[str, float]:
        """The weighted event scores whose change is the reward (module docstring)."""
        mem = self.pyboy.memory
        raw = {"level": level_score(self._max_level_sum), "caught": caught(mem),
               "opponent_level": self._max_opponent, "heal": self._healed, "tiles": len(self._tiles),
               "badges": badges(mem), "blackout": self._blackouts}
        return {name: REWARD_WEIGHTS[name] * float(value) for name, value in raw.items()}

    def _observe(self, interactions: dict[str, bool],
                 parts: dict[str, float] | None = None) -> tuple[dict, dict]:
        mem = self.pyboy.memory
        map_id, x, y = position(mem)
        levels = party_levels(mem)
        oracle = {
            "map_id": float(map_id), "x": float(x), "y": float(y),
            "segment": float(path_segment(map_id)), "max_segment": float(self._max_segment),
            "maps_visited": float(len(self._maps)), "party_size": float(party_size(mem)),
            "max_level": float(max(levels, default=0)), "level_sum": float(sum(levels)),
            "badges": float(badges(mem)), "caught": float(caught(mem)), "hp_fraction": hp_fraction(mem),
            "in_battle": float(in_battle(mem)), "tiles_seen": float(len(self._tiles)),
            "blackouts": float(self._blackouts),
        }
        frame = self.render()
        screen = frame[::self.frame_scale, ::self.frame_scale] if self.frame_scale > 1 else frame
        parts = parts if parts is not None else dict.fromkeys(REWARD_WEIGHTS, 0.0)
        return ({"image": resize(screen, AGENT_RES)},
                contract_info(interactions, oracle, oracle_score(oracle), {"main": frame}, parts))


def oracle_score(oracle: dict[str, float]) -> float:
    """The Pokemon progress proxy (module docstring): path segment, badges, catches, levels."""
    return (max(oracle["max_segment"], 0.0) + 5.0 * oracle["badges"] + oracle["caught"]
            + oracle["level_sum"] / 10.0)


def record_start_state(rom: str | os.PathLike, out: str | os.PathLike, window: str = "SDL2",
                       max_frames: int | None = None) -> Path:
    """Play ``rom`` in a PyBoy window until it is closed (or ``max_frames``), then save the state to ``out``."""
    out = Path(out)
    pyboy = PyBoy(str(rom), window=window, sound_emulated=False)
    frames = 0
    while pyboy.tick() and (max_frames is None or frames < max_frames):
        frames += 1
    buffer = io.BytesIO()
    pyboy.save_state(buffer)
    pyboy.stop(save=False)
    atomic_write_bytes(out, buffer.getvalue())
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sensei.envs.pokemon ROM OUT.state``: play to the start point, close the window."""
    parser = argparse.ArgumentParser(
        prog="python -m sensei.envs.pokemon",
        description="Make the start state of pokemon:red: play in the window to the point the paper "
                    "starts from (Oak's Parcel delivered, Pokedex and Poke Balls received), then close "
                    f"the window; the state is saved to OUT. Use it with {STATE_ENV}=OUT.")
    parser.add_argument("rom", help="your Pokemon Red ROM")
    parser.add_argument("out", help="where to write the PyBoy save state")
    args = parser.parse_args(argv)
    print(f"saved {record_start_state(args.rom, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
