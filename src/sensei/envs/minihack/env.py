"""The MiniHack key tasks as sensei envs: :class:`KeyRoomEnv` and :class:`KeyChestEnv`."""

from __future__ import annotations

import abc
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from sensei.envs.base import AGENT_RES, ContractEnv, contract_info, resize
from sensei.envs.minihack.levels import (
    MOVES,
    Level,
    Pos,
    bfs_distances,
    keychest_level,
    keyroom_level,
)
from sensei.envs.minihack.nethack import (
    CHEST_GLYPH,
    CLOSED_DOOR_GLYPHS,
    COMPASS,
    DOOR_GLYPHS,
    DOWNSTAIR_GLYPH,
    FLOOR_GLYPH,
    GLYPH_TO_CELL,
    KEY_GLYPH,
    MOVE_KEY,
    OTHER_CELL,
    STONE_GLYPH,
    TILE_PX,
    TOURIST_GLYPH,
    UPSTAIR_GLYPH,
    NetHackLevel,
    nethack,
    render_view,
)
from sensei.errors import EnvError

KEYROOM_ACTIONS: tuple[str, ...] = ("N", "E", "S", "W", "NE", "SE", "SW", "NW", "APPLY")
KEYCHEST_ACTIONS: tuple[str, ...] = ("N", "E", "S", "W", "OPEN")
KEYROOM_INTERACTIONS: tuple[str, ...] = ("key_picked_up", "at_door_with_key", "door_opened",
                                         "exit_reached")
KEYCHEST_INTERACTIONS: tuple[str, ...] = ("key_picked_up", "at_chest_with_key", "chest_opened")

VIEW_RADIUS = 2  # tiles each side of the agent: a 5x5-tile view
FRAME_PX = (2 * VIEW_RADIUS + 1) * TILE_PX  # 80
SUCCESS_REWARD = 1.0
STILL_PENALTY = -0.01  # an action that leaves the screen (the whole map) unchanged
IMAGE_CACHE_SIZE = 1024  # 64x64 images kept per env, keyed by their view's glyphs (12 MB)


def oracle_score(oracle: dict[str, float]) -> float:
    """The MiniHack oracle interestingness: the rung of the task ladder (module docstring)."""
    if oracle["success"]:
        return 7.0
    if oracle.get("door_open", 0.0):
        return 6.0 if oracle["exit_in_view"] else 5.0
    if oracle["has_key"]:
        if oracle["adjacent_target"]:
            return 4.0
        return 3.0 if oracle["target_in_view"] else 2.0
    return 1.0 if oracle["key_in_view"] or oracle["target_in_view"] else 0.0


class MiniHackKeyEnv(ContractEnv, abc.ABC):
    """Shared machinery of the key tasks: per-reset levels, egocentric tiles, key pickup, rewards.

    A task sets the class attributes and implements :meth:`_act` (its non-move action) and
    :meth:`_task_interactions`; :meth:`_update` and :meth:`_task_oracle` add task state.
    """

    action_names: tuple[str, ...] = ()
    default_max_steps: int = 0
    frame_names = ("main",)
    #: Lays out a level from the env's RNG.
    make_level: Callable[[np.random.Generator], Level]
    #: Glyphs that draw the task's target (door / chest) in the frame.
    target_glyphs: frozenset[int] = frozenset()
    #: Manhattan distances to the target that count as ``adjacent_target``.
    adjacent_distances: tuple[int, ...] = (1,)
    #: Whether moves include the diagonals.
    diagonal: bool = False

    def __init__(self, max_steps: int | None = None, symbolic: bool = False):
        self.max_steps = int(max_steps) if max_steps is not None else self.default_max_steps
        if self.max_steps < 1:
            raise EnvError(f"max_steps must be >= 1, got {max_steps}")
        self.num_moves = 8 if self.diagonal else 4
        self.action_space = gym.spaces.Discrete(len(self.action_names))
        spaces = {
            "image": gym.spaces.Box(0, 255, (AGENT_RES, AGENT_RES, 3), np.uint8),
            "vector": gym.spaces.Box(0.0, 1.0, (1,), np.float32),
        }
        self.symbolic = bool(symbolic)
        if self.symbolic:  # the view's glyphs as ids of nethack.CELL_GLYPHS
            spaces["cells"] = gym.spaces.Box(0, OTHER_CELL, (2 * VIEW_RADIUS + 1,) * 2, np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        #: The current level; its layout is the privileged state (map coordinates).
        self.level = self.make_level(np.random.default_rng(0))
        self._game = NetHackLevel(
            des_file=self.level.des, actions=COMPASS, autopickup=False,
            observation_keys=("glyphs", "blstats", "inv_letters"),
            max_episode_steps=1 << 30, penalty_step=0.0)
        self._offset = (0, 0)  # screen minus map coordinates
        self._start_letters: frozenset[int] = frozenset()
        self._has_key = self._success = self._game_over = False
        self._steps = 0
        self._view = np.full((2 * VIEW_RADIUS + 1,) * 2, STONE_GLYPH, dtype=np.int64)
        self._frame = render_view(self._view)
        self._oracle_now: dict[str, float] = {}
        self._image_cache: dict[bytes, np.ndarray] = {}

    @abc.abstractmethod
    def _act(self, action: int) -> bool:
        """Carry out the task's non-move action; True if that solved the task."""

    @abc.abstractmethod
    def _task_interactions(self, before: dict[str, float],
                           oracle: dict[str, float]) -> dict[str, bool]:
        """The task's interactions of a step, from the oracle before and after it."""

    def _update(self) -> bool:
        """Refresh task state after a reset or step; True if the task is solved now."""
        return False

    def _task_oracle(self) -> dict[str, float]:
        return {}

    # -- gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.level = self.make_level(self.np_random)
        self._game.update(self.level.des)
        core, disp = (int(s) for s in self.np_random.integers(0, 2**62, size=2))
        self._game.seed(core, disp, reseed=False)
        self._game.reset()
        self._glyphs = self._game.buffer("glyphs")  # (21, 79) int16, [row, column]
        self._blstats = self._game.buffer("blstats")
        self._inv_letters = self._game.buffer("inv_letters")  # (55,) uint8, 0 = empty slot
        screen_x, screen_y = self._screen_agent()
        self._offset = (screen_x - self.level.start[0], screen_y - self.level.start[1])
        self._start_letters = self._letters()
        self._has_key = self._success = self._game_over = False
        self._steps = 0
        self._dist_to_key = bfs_distances(self.level, self.level.key, self.diagonal)
        self._dist_to_target = bfs_distances(self.level, self.level.target, self.diagonal)
        self._on_reset()
        self._update()
        self._frame = self._render()
        self._oracle_now = self._oracle()
        return self._observe(dict.fromkeys(self.interaction_names, False))

    def step(self, action):
        action = int(action)
        if not 0 <= action < len(self.action_names):
            raise ValueError(f"action {action} is outside 0..{len(self.action_names) - 1} "
                             f"({', '.join(self.action_names)})")
        before, previous_screen = self._oracle_now, self._glyphs.copy()
        self._steps += 1
        if action < self.num_moves:
            self._game_over = self._game.send(MOVE_KEY[MOVES[action]])
        else:
            self._success = self._act(action) or self._success
        if not self._has_key and not self._game_over and self.agent_pos() == self.level.key:
            self._game_over = self._game.send(int(nethack.Command.PICKUP))
        self._has_key = bool(self._letters() - self._start_letters)
        self._success = self._update() or self._success
        self._frame = self._render()
        self._oracle_now = oracle = self._oracle()
        interactions = {"key_picked_up": bool(oracle["has_key"] and not before["has_key"])}
        interactions.update(self._task_interactions(before, oracle))
        if self._success:
            reward = SUCCESS_REWARD
        else:
            reward = STILL_PENALTY if np.array_equal(self._glyphs, previous_screen) else 0.0
        terminated = self._success or self._game_over
        truncated = not terminated and self._steps >= self.max_steps
        obs, info = self._observe(interactions)
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        """The annotation frame: the 80x80 egocentric view."""
        return self._frame

    def close(self) -> None:
        self._game.close()
        super().close()

    # -- state

    def agent_pos(self) -> Pos:
        """The agent's position in map coordinates (those of :attr:`level`)."""
        x, y = self._screen_agent()
        return x - self._offset[0], y - self._offset[1]

    @property
    def has_key(self) -> bool:
        """Whether the agent holds an item it did not start with (the key)."""
        return self._has_key

    @property
    def view_glyphs(self) -> np.ndarray:
        """The glyphs of the current frame, ``(5, 5)``; :func:`render_view` redraws them."""
        return self._view.copy()

    def _on_reset(self) -> None:
        """Task state to set up once the level is loaded."""

    def _letters(self) -> frozenset[int]:
        return frozenset(self._inv_letters.tobytes()) - {0}

    def _screen_agent(self) -> Pos:
        return int(self._blstats[nethack.NLE_BL_X]), int(self._blstats[nethack.NLE_BL_Y])

    def _glyph_at(self, pos: Pos) -> int:
        return int(self._glyphs[pos[1] + self._offset[1], pos[0] + self._offset[0]])

    def _shown(self, pos: Pos | None, glyphs: frozenset[int]) -> bool:
        """Whether the frame draws one of ``glyphs`` at map position ``pos``."""
        if pos is None:
            return False
        ax, ay = self.agent_pos()
        if max(abs(pos[0] - ax), abs(pos[1] - ay)) > VIEW_RADIUS or pos == (ax, ay):
            return False
        return self._glyph_at(pos) in glyphs

    def _render(self) -> np.ndarray:
        x, y = self._screen_agent()
        rows, cols = self._glyphs.shape
        view = np.full((2 * VIEW_RADIUS + 1,) * 2, STONE_GLYPH, dtype=np.int64)
        top, left = y - VIEW_RADIUS, x - VIEW_RADIUS
        r0, r1 = max(top, 0), min(y + VIEW_RADIUS + 1, rows)
        c0, c1 = max(left, 0), min(x + VIEW_RADIUS + 1, cols)
        view[r0 - top:r1 - top, c0 - left:c1 - left] = self._glyphs[r0:r1, c0:c1]
        view[view == UPSTAIR_GLYPH] = FLOOR_GLYPH
        view[VIEW_RADIUS, VIEW_RADIUS] = TOURIST_GLYPH
        self._view = view
        return render_view(view)

    def _oracle(self) -> dict[str, float]:
        ax, ay = self.agent_pos()
        target = self.level.target
        key_shown = not self._has_key and self._shown(self.level.key, frozenset((KEY_GLYPH,)))
        oracle = {
            "has_key": float(self._has_key),
            "key_in_view": float(key_shown),
            "target_in_view": float(self._shown(target, self.target_glyphs)),
            "dist_to_key": 0.0 if self._has_key else float(self._dist_to_key[ay, ax]),
            "dist_to_target": float(self._dist_to_target[ay, ax]),
            "adjacent_target": float(abs(target[0] - ax) + abs(target[1] - ay)
                                     in self.adjacent_distances),
            "success": float(self._success),
            "agent_x": float(ax),
            "agent_y": float(ay),
        }
        oracle.update(self._task_oracle())
        return oracle

    def _observe(self, interactions: dict[str, bool]) -> tuple[dict, dict]:
        # Resizing is most of a step's cost and views repeat a lot within a level.
        view_key = self._view.tobytes()
        image = self._image_cache.get(view_key)
        if image is None:
            if len(self._image_cache) >= IMAGE_CACHE_SIZE:
                self._image_cache.clear()
            image = self._image_cache[view_key] = resize(self._frame, AGENT_RES)
        obs = {
            "image": image.copy(),
            "vector": np.array([float(self._has_key)], dtype=np.float32),
        }
        if self.symbolic:
            obs["cells"] = GLYPH_TO_CELL[self._view]
        return obs, contract_info(interactions, self._oracle_now, oracle_score(self._oracle_now),
                                  {"main": self._frame})


class KeyRoomEnv(MiniHackKeyEnv):
    """``minihack:KeyRoom-S15``: fetch the key, unlock the subroom's door, reach the exit stairs."""

    action_names = KEYROOM_ACTIONS
    interaction_names = KEYROOM_INTERACTIONS
    default_max_steps = 600
    target_glyphs = DOOR_GLYPHS
    diagonal = True

    make_level = staticmethod(keyroom_level)

    def _on_reset(self) -> None:
        self._dist_to_exit = bfs_distances(self.level, self.level.exit, diagonal=True)
        self._door_open = False

    def _act(self, action: int) -> bool:
        (ax, ay), (door_x, door_y) = self.agent_pos(), self.level.target
        direction = (door_x - ax, door_y - ay)
        if not self._has_key or self._door_open or abs(direction[0]) + abs(direction[1]) != 1:
            return False
        # The key is the one item the agent did not start with.
        (key_letter,) = self._letters() - self._start_letters
        move = MOVE_KEY[direction]
        # MiniHack's macro: apply the key towards the door, confirm, walk into it until it opens.
        self._game_over = self._game.send(int(nethack.Command.APPLY), key_letter, move, ord("y"))
        for _ in range(50):
            if self._game_over or self._glyph_at(self.level.target) not in CLOSED_DOOR_GLYPHS:
                break
            self._game_over = self._game.send(move)
        return False

    def _update(self) -> bool:
        door_glyph = self._glyph_at(self.level.target)
        self._door_open = self._door_open or door_glyph in DOOR_GLYPHS - CLOSED_DOOR_GLYPHS
        return self.agent_pos() == self.level.exit

    def _task_oracle(self) -> dict[str, float]:
        ax, ay = self.agent_pos()
        return {
            "door_open": float(self._door_open),
            "exit_in_view": float(self._shown(self.level.exit, frozenset((DOWNSTAIR_GLYPH,)))),
            "dist_to_exit": float(self._dist_to_exit[ay, ax]),
        }

    def _task_interactions(self, before: dict[str, float],
                           oracle: dict[str, float]) -> dict[str, bool]:
        return {
            "at_door_with_key": bool(oracle["has_key"] and oracle["adjacent_target"]
                                     and not oracle["door_open"]),
            "door_opened": bool(oracle["door_open"] and not before["door_open"]),
            "exit_reached": bool(oracle["success"]),
        }


class KeyChestEnv(MiniHackKeyEnv):
    """``minihack:KeyChest``: fetch the key from one room and open the chest in another."""

    action_names = KEYCHEST_ACTIONS
    interaction_names = KEYCHEST_INTERACTIONS
    default_max_steps = 800
    target_glyphs = frozenset((CHEST_GLYPH,))
    adjacent_distances = (0, 1)

    make_level = staticmethod(keychest_level)

    def _act(self, action: int) -> bool:
        (chest_x, chest_y), (ax, ay) = self.level.target, self.agent_pos()
        return self._has_key and abs(chest_x - ax) + abs(chest_y - ay) <= 1

    def _task_interactions(self, before: dict[str, float],
                           oracle: dict[str, float]) -> dict[str, bool]:
        return {
            "at_chest_with_key": bool(oracle["has_key"] and oracle["adjacent_target"]),
            "chest_opened": bool(oracle["success"]),
        }


ENVS: dict[str, type[MiniHackKeyEnv]] = {"KeyRoom-S15": KeyRoomEnv, "KeyChest": KeyChestEnv}
