"""The paper's MiniHack tasks ``minihack:KeyRoom-S15`` and ``minihack:KeyChest`` (env contract).

Levels
    Both envs write a fresh des-file level every reset, laid out in Python from the env's
    ``np_random``, so the privileged layout (walls, doors, key, target, exit) is known exactly
    and the same seed gives the same level (NetHack's own RNGs are seeded from ``np_random``
    too). Compiling the level takes ~5 ms of a reset.

    * ``KeyRoom-S15``: MiniHack's ``KeyRoom-S15`` (``key_and_door_tmp.des`` with room size 15,
      subroom size 5): a lit 15x15 room holding a 5x5 subroom whose only door is locked, the
      key "The Master Key of Thievery" somewhere in the big room, the down staircase (the exit)
      inside the subroom. Subroom, door (never facing the outer wall), key, exit and start
      are drawn uniformly. 600 steps by default (the paper: 1.5x MiniHack's 400).
    * ``KeyChest`` (the paper's own task): the layout of MiniGrid's ``KeyCorridorS4R3``, a
      10x10 grid of 3x3 rooms of 2x2 cells whose middle column is an open corridor; the
      chest is in a random room on one side behind the one door it has, the key in a random
      room on the other side (which side is the chest's is drawn too: MiniGrid always uses
      the right), the agent starts in the middle of the corridor, and doors are added between
      random neighbouring rooms until every room is reachable, as MiniGrid's ``connect_all``
      does. MiniGrid locks the door of the object's room; here every door is closed but
      unlocked and NetHack opens it when the agent walks into it, so moves and ``OPEN``
      solve the task. 800 steps by default.

Actions
    KeyRoom: MiniHack's KeyRoom actions without ``PICKUP`` (:data:`KEYROOM_ACTIONS`): the 8
    compass moves and ``APPLY``, which, holding the key orthogonally in front of the locked
    door, unlocks and opens it in one step (MiniHack's own macro; NetHack only opens doors
    orthogonally) and otherwise does nothing.
    KeyChest (:data:`KEYCHEST_ACTIONS`): ``N, E, S, W`` and ``OPEN``, which ends the episode
    with success when the agent holds the key and stands on the chest or orthogonally next
    to it, and otherwise does nothing.
    Both: autopickup is done by the env, stepping onto the key picks it up within the same
    step (NetHack's own autopickup would pick up the chest as well).

Observations
    ``info["frames"]["main"]``: the egocentric view, +-2 tiles around the agent, drawn from
    NetHack's glyphs with MiniHack's 16 px tiles: 80x80. The agent is always drawn as a
    Tourist (the paper renders every character as one) and the entrance (up) staircase as
    floor. ``obs["image"]`` is that frame box-filtered to 64x64; ``obs["vector"]`` is float32
    ``(1,)``, 1.0 once the agent holds an item that was not in its starting inventory.

Reward
    1 on success (KeyRoom: standing on the exit; KeyChest: opening the chest, both end the
    episode), otherwise -0.01 when the action left the screen unchanged, else 0. "The
    screen" is NetHack's whole map (its glyphs), not the 5x5 crop: a move across open floor
    changes where the agent stands on it and is free, while bumps into walls and actions
    that do nothing cost -0.01 (the crop alone would penalise most moves in KeyRoom's big
    room, where the floor around the agent looks the same after a step). NetHack itself
    ends the episode (terminated, no reward) only if the character dies, which here means
    starving: it faints from ~900 game turns on, beyond the default episode lengths.

Speed
    Random actions, 2 shared CPU cores, resets included: ~5.5k steps/s (KeyRoom-S15) and
    ~6k steps/s (KeyChest); a reset takes ~15-20 ms. Stock MiniHack with its ``pixel_crop``
    rendering gives ~1.3k steps/s on the same machine.

Interactions (``info["interactions"]``, True on the step the event happens)
    ``key_picked_up`` (only on the pickup step); KeyRoom: ``at_door_with_key`` (holding the
    key orthogonally in front of the still-locked door, on every such step),
    ``door_opened``, ``exit_reached``; KeyChest: ``at_chest_with_key`` (holding the key on or
    orthogonally next to the chest, every such step), ``chest_opened``.

Oracle of interestingness
    In the spirit of the paper's Robodesk oracle (an object within reach, a task stage
    reached, a solved task), a MiniHack state is more interesting the further it is along
    the chain the task needs, and seeing a task object counts as a first step because the
    frame (what an annotator sees) changes meaning once it shows one. ``info["oracle"]``
    holds the privileged features (floats): ``has_key``, ``key_in_view`` /
    ``target_in_view`` (the key / the target -- KeyRoom's door, KeyChest's chest -- is drawn
    in the frame), ``dist_to_key`` / ``dist_to_target`` (shortest-path steps, 0 for the key
    once held), ``adjacent_target`` (orthogonally next to the target; KeyChest: or on it),
    ``success``, the agent's map position ``agent_x`` / ``agent_y``, and for KeyRoom
    ``door_open``, ``exit_in_view``, ``dist_to_exit``. ``oracle_score`` is a ladder
    (:func:`oracle_score`): 0 nothing, 1 key or target in view, 2 holding the key, 3 holding
    it with the target in view, 4 holding it next to the target, 5 door open (KeyRoom),
    6 door open with the exit in view (KeyRoom), 7 success. Distances are not in the score:
    an annotator cannot see how far an unseen key is.
"""

from __future__ import annotations

import abc
import difflib
import os
import shutil
import subprocess
import warnings
from collections import deque
from dataclasses import dataclass
from functools import cache
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from sensei.envs.base import AGENT_RES, ContractEnv, contract_info, resize
from sensei.errors import EnvError

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # minihack imports the deprecated pkg_resources
    from minihack import MiniHackNavigation
    from minihack.base import HACKDIR, LIB_DIR
    from minihack.tiles import GlyphMapper
from nle import nethack

NAMES: tuple[str, ...] = ("KeyRoom-S15", "KeyChest")

KEYROOM_ACTIONS: tuple[str, ...] = ("N", "E", "S", "W", "NE", "SE", "SW", "NW", "APPLY")
KEYCHEST_ACTIONS: tuple[str, ...] = ("N", "E", "S", "W", "OPEN")
KEYROOM_INTERACTIONS: tuple[str, ...] = ("key_picked_up", "at_door_with_key", "door_opened",
                                         "exit_reached")
KEYCHEST_INTERACTIONS: tuple[str, ...] = ("key_picked_up", "at_chest_with_key", "chest_opened")

VIEW_RADIUS = 2  # tiles each side of the agent: a 5x5-tile view
TILE_PX = 16
FRAME_PX = (2 * VIEW_RADIUS + 1) * TILE_PX  # 80
SUCCESS_REWARD = 1.0
STILL_PENALTY = -0.01  # an action that leaves the screen (the whole map) unchanged
KEY_NAME = "The Master Key of Thievery"
IMAGE_CACHE_SIZE = 1024  # 64x64 images kept per env, keyed by their view's glyphs (12 MB)
UNREACHABLE = 10_000  # bfs_distances of a cell with no path

# (dx, dy) of each move, in KEYROOM_ACTIONS order; KeyChest uses the first four.
_MOVES: tuple[tuple[int, int], ...] = ((0, -1), (1, 0), (0, 1), (-1, 0),
                                       (1, -1), (1, 1), (-1, 1), (-1, -1))
_COMPASS = (nethack.CompassDirection.N, nethack.CompassDirection.E, nethack.CompassDirection.S,
            nethack.CompassDirection.W, nethack.CompassDirection.NE, nethack.CompassDirection.SE,
            nethack.CompassDirection.SW, nethack.CompassDirection.NW)
_MOVE_KEY = dict(zip(_MOVES, (int(c) for c in _COMPASS)))


def _cmap_glyphs(explanation: str) -> tuple[int, ...]:
    return tuple(nethack.GLYPH_CMAP_OFF + i for i in range(nethack.MAXPCHARS)
                 if nethack.symdef.from_idx(i).explanation == explanation)


def _object_glyph(name: str) -> int:
    for otyp in range(nethack.NUM_OBJECTS):
        if nethack.OBJ_NAME(nethack.objclass(otyp)) == name:
            return nethack.GLYPH_OBJ_OFF + otyp
    raise EnvError(f"NetHack has no object {name!r}; is nle 1.x installed?")


def _monster_glyph(name: str) -> int:
    for index in range(nethack.NUMMONS):
        if nethack.permonst(index).mname == name:
            return nethack.GLYPH_MON_OFF + index
    raise EnvError(f"NetHack has no monster {name!r}; is nle 1.x installed?")


STONE_GLYPH = nethack.GLYPH_CMAP_OFF  # S_stone is defsym 0: unexplored, drawn black
FLOOR_GLYPH = _cmap_glyphs("floor of a room")[0]
UPSTAIR_GLYPH = _cmap_glyphs("staircase up")[0]
DOWNSTAIR_GLYPH = _cmap_glyphs("staircase down")[0]
CLOSED_DOOR_GLYPHS = frozenset(_cmap_glyphs("closed door"))
DOOR_GLYPHS = CLOSED_DOOR_GLYPHS | frozenset(_cmap_glyphs("open door") + _cmap_glyphs("doorway"))
TOURIST_GLYPH = _monster_glyph("tourist")
KEY_GLYPH = _object_glyph("skeleton key")
CHEST_GLYPH = _object_glyph("chest")


@cache
def tile_table() -> np.ndarray:
    """MiniHack's RGB tile of every NetHack glyph: uint8 ``(MAX_GLYPH, 16, 16, 3)``."""
    tiles = GlyphMapper().tiles  # {tile id: (16, 16, 3)}
    glyph2tile = np.asarray(nethack.glyph2tile)
    return np.stack([tiles[int(glyph2tile[glyph])] for glyph in range(nethack.MAX_GLYPH)])


def render_view(view_glyphs: np.ndarray) -> np.ndarray:
    """Draw an ``(h, w)`` glyph array as uint8 ``(16h, 16w, 3)`` pixels (re-render stored views)."""
    h, w = view_glyphs.shape
    tiles = tile_table()[view_glyphs]  # (h, w, 16, 16, 3)
    return tiles.transpose(0, 2, 1, 3, 4).reshape(h * TILE_PX, w * TILE_PX, 3)


# ---------------------------------------------------------------- levels

Pos = tuple[int, int]  # (x, y) map coordinates: x to the right, y down


@dataclass(frozen=True)
class Level:
    """A generated level: its des-file text and the privileged layout the oracle reads."""

    des: str
    walls: np.ndarray  # bool (H, W), indexed [y, x]: cells nobody can stand on
    doors: tuple[Pos, ...]
    start: Pos
    key: Pos
    target: Pos  # KeyRoom: the locked door; KeyChest: the chest
    exit: Pos | None = None  # KeyRoom: the down staircase


def _des(rows: list[str], start: Pos, body: list[str]) -> str:
    height, width = len(rows), len(rows[0])
    return "\n".join([
        'MAZE: "mylevel",\' \'', "INIT_MAP:solidfill,' '", "GEOMETRY:center,center",
        "MAP", *rows, "ENDMAP",
        f'REGION:(0,0,{width - 1},{height - 1}),lit,"ordinary"',
        f"BRANCH:({start[0]},{start[1]},{start[0]},{start[1]}),(0,0,0,0)",
        *body, "",
    ])


def _key_line(pos: Pos) -> str:
    return f"OBJECT:('(',\"skeleton key\"),({pos[0]},{pos[1]}),blessed,0,name:\"{KEY_NAME}\""


def _pick(rng: np.random.Generator, cells: list[Pos], n: int = 1) -> list[Pos]:
    chosen = rng.choice(len(cells), size=n, replace=False)
    return [cells[int(i)] for i in chosen]


def keyroom_level(rng: np.random.Generator, room: int = 15, subroom: int = 5) -> Level:
    """MiniHack KeyRoom: a ``room``-square lit room, a locked ``subroom`` in it with the exit."""
    size, box = room + 2, subroom + 2  # with walls
    chars = np.full((size, size), ".", dtype="<U1")
    chars[[0, -1], :] = "-"
    chars[1:-1, [0, -1]] = "|"
    bx, by = (int(v) for v in rng.integers(1, room - box + 2, size=2))  # subroom's top-left wall
    chars[[by, by + box - 1], bx:bx + box] = "-"
    chars[by + 1:by + box - 1, [bx, bx + box - 1]] = "|"
    # A door on a side whose outside cell is floor of the big room (not the outer wall).
    sides = [side for side, free in (("N", by > 1), ("S", by + box < size - 1),
                                     ("W", bx > 1), ("E", bx + box < size - 1)) if free]
    side = sides[int(rng.integers(len(sides)))]
    along = int(rng.integers(1, box - 1))
    door = {"N": (bx + along, by), "S": (bx + along, by + box - 1),
            "W": (bx, by + along), "E": (bx + box - 1, by + along)}[side]
    chars[door[1], door[0]] = "+"
    inside = [(x, y) for y in range(by + 1, by + box - 1) for x in range(bx + 1, bx + box - 1)]
    outside = [(x, y) for y in range(1, size - 1) for x in range(1, size - 1)
               if not (bx <= x < bx + box and by <= y < by + box)]
    (exit_pos,) = _pick(rng, inside)
    start, key = _pick(rng, outside, 2)
    rows = ["".join(row) for row in chars]
    body = [f"DOOR:locked,({door[0]},{door[1]})", f"STAIR:({exit_pos[0]},{exit_pos[1]}),down",
            _key_line(key)]
    return Level(des=_des(rows, start, body), walls=np.isin(chars, ("-", "|")), doors=(door,),
                 start=start, key=key, target=door, exit=exit_pos)


def keychest_level(rng: np.random.Generator, rows: int = 3, room: int = 4) -> Level:
    """KeyChest: MiniGrid KeyCorridorS4R3's layout, the key in one room and the chest in another."""
    step = room - 1  # rooms share walls
    size = step * 3 + 1
    chars = np.full((rows * step + 1, size), ".", dtype="<U1")
    chars[::step, :] = "-"
    chars[:, ::step] = "|"
    chars[::step, ::step] = "-"
    for j in range(1, rows):  # the middle column is one corridor
        chars[j * step, step + 1:2 * step] = "."

    def interior(col: int, row: int) -> list[Pos]:
        return [(x, y) for y in range(row * step + 1, (row + 1) * step)
                for x in range(col * step + 1, (col + 1) * step)]

    def add_door(a: tuple[int, int], b: tuple[int, int]) -> Pos:
        (ca, ra), (cb, rb) = a, b
        offset = 1 + int(rng.integers(room - 2))
        pos = ((max(ca, cb) * step, ra * step + offset) if ra == rb
               else (ca * step + offset, max(ra, rb) * step))
        chars[pos[1], pos[0]] = "+"
        return pos

    chest_col = 2 if rng.integers(2) else 0
    key_col = 2 - chest_col
    chest_room = (chest_col, int(rng.integers(rows)))
    doors = {frozenset((chest_room, (1, chest_room[1]))): add_door((1, chest_room[1]), chest_room)}
    links = {frozenset(((1, j), (1, j + 1))) for j in range(rows - 1)} | set(doors)

    def reachable() -> set[tuple[int, int]]:
        seen, todo = {(1, 0)}, [(1, 0)]
        while todo:
            cur = todo.pop()
            for link in links:
                if cur in link:
                    (other,) = link - {cur}
                    if other not in seen:
                        seen.add(other)
                        todo.append(other)
        return seen

    # MiniGrid's connect_all: doors between random neighbours (never into the chest's room).
    while len(reachable()) < 3 * rows:
        col, row = int(rng.integers(3)), int(rng.integers(rows))
        dx, dy = _MOVES[int(rng.integers(4))]
        other = (col + dx, row + dy)
        pair = frozenset(((col, row), other))
        if not (0 <= other[0] < 3 and 0 <= other[1] < rows) or pair in links:
            continue
        if chest_room in pair:
            continue
        doors[pair] = add_door((col, row), other)
        links.add(pair)

    (chest,) = _pick(rng, interior(*chest_room))
    (key,) = _pick(rng, interior(key_col, int(rng.integers(rows))))
    (start,) = _pick(rng, interior(1, rows // 2))
    door_list = tuple(doors.values())
    body = [f"DOOR:closed,({x},{y})" for x, y in door_list]
    body += [_key_line(key), f"OBJECT:('(',\"chest\"),({chest[0]},{chest[1]})"]
    map_rows = ["".join(row) for row in chars]
    return Level(des=_des(map_rows, start, body), walls=np.isin(chars, ("-", "|")),
                 doors=door_list, start=start, key=key, target=chest)


def bfs_distances(level: Level, goal: Pos, diagonal: bool) -> np.ndarray:
    """Shortest-path steps from every cell to ``goal`` (``UNREACHABLE`` if none), moving as NetHack.

    Doors count as walkable; NetHack forbids diagonal moves into or out of a doorway.
    """
    height, width = level.walls.shape
    walls = level.walls.tolist()  # plain lists: this loop runs every reset
    dist = [[UNREACHABLE] * width for _ in range(height)]
    doors = set(level.doors)
    moves = _MOVES if diagonal else _MOVES[:4]
    dist[goal[1]][goal[0]] = 0
    todo = deque([goal])
    while todo:
        x, y = todo.popleft()
        here = dist[y][x]
        for dx, dy in moves:
            nx, ny = x + dx, y + dy
            if not (0 <= nx < width and 0 <= ny < height) or walls[ny][nx]:
                continue
            if dist[ny][nx] != UNREACHABLE:
                continue
            if dx and dy and ((x, y) in doors or (nx, ny) in doors):
                continue
            dist[ny][nx] = here + 1
            todo.append((nx, ny))
    return np.array(dist, dtype=np.int32)


# ---------------------------------------------------------------- envs

class _NetHackLevel(MiniHackNavigation):
    """A MiniHack level stepped by keystrokes; the sensei env, not NetHack, decides success."""

    def _is_episode_end(self, observation):
        return self.StepStatus.RUNNING

    def _patch_nhdat(self, des_file: str) -> None:
        """Compile the level into this game's nhdat as MiniHack's script does, in 2 processes not 7.

        MiniHack runs a bash script per level (~40 ms); calling its two tools directly takes ~4 ms,
        which matters because every reset writes a new level.
        """
        vardir = self.nethack._vardir  # the game's private copy of NetHack's data files
        lib = os.path.join(vardir, "lib")
        if not os.path.isdir(lib):
            shutil.copytree(LIB_DIR, lib)
        with open(os.path.join(lib, "mylevel.des"), "w") as f:
            f.write(des_file)
        compiled = subprocess.run([os.path.join(HACKDIR, "lev_comp"), "mylevel.des"], cwd=lib,
                                  capture_output=True, text=True)
        os.remove(os.path.join(lib, "mylevel.des"))
        if compiled.returncode != 0:
            raise EnvError(f"NetHack's lev_comp rejected the generated level: "
                           f"{(compiled.stderr or compiled.stdout).strip()}")
        subprocess.run([os.path.join(HACKDIR, "dlb"), "cf", "nhdat", *sorted(os.listdir(lib))],
                       cwd=lib, check=True, capture_output=True)
        os.replace(os.path.join(lib, "nhdat"), os.path.join(vardir, "nhdat"))

    def buffer(self, key: str) -> np.ndarray:
        """NLE's array for observation ``key`` (after a reset); NetHack rewrites it in place."""
        return self.last_observation[self._observation_keys.index(key)]

    def send(self, *keys: int) -> bool:
        """Type ``keys``, then skip --More-- and decline questions as NLE does; True if it ended."""
        observation, done = None, False
        for key in keys:
            observation, done = self.nethack.step(key)
        observation, done = self._perform_known_steps(observation, done, exceptions=True)
        self.last_observation = observation
        return bool(done)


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

    def __init__(self, max_steps: int | None = None):
        self.max_steps = int(max_steps) if max_steps is not None else self.default_max_steps
        if self.max_steps < 1:
            raise EnvError(f"max_steps must be >= 1, got {max_steps}")
        self.num_moves = 8 if self.diagonal else 4
        self.action_space = gym.spaces.Discrete(len(self.action_names))
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (AGENT_RES, AGENT_RES, 3), np.uint8),
            "vector": gym.spaces.Box(0.0, 1.0, (1,), np.float32),
        })
        #: The current level; its layout is the privileged state (map coordinates).
        self.level = self.make_level(np.random.default_rng(0))
        self._game = _NetHackLevel(
            des_file=self.level.des, actions=_COMPASS, autopickup=False,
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
            self._game_over = self._game.send(_MOVE_KEY[_MOVES[action]])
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
        move = _MOVE_KEY[direction]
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


_ENVS: dict[str, type[MiniHackKeyEnv]] = {"KeyRoom-S15": KeyRoomEnv, "KeyChest": KeyChestEnv}


def make(name: str, max_steps: int | None = None, **kwargs: Any) -> MiniHackKeyEnv:
    """Build ``minihack:<name>`` (one of :data:`NAMES`); ``max_steps`` overrides its length."""
    if name not in _ENVS:
        close = difflib.get_close_matches(name, NAMES, n=1, cutoff=0.0)
        raise EnvError(f"unknown MiniHack task {name!r} (known: {', '.join(NAMES)}); "
                       f"did you mean 'minihack:{close[0]}'?")
    if kwargs:
        raise EnvError(f"minihack:{name} takes no option {', '.join(map(repr, kwargs))} "
                       f"(it accepts max_steps)")
    env = _ENVS[name](max_steps=max_steps)
    env.env_id = f"minihack:{name}"
    return env
