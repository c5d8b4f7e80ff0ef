"""MiniGrid tasks under the sensei env contract (a cheap CPU stand-in for MiniHack).

Ids are ``minigrid:<Name>`` for the gymnasium id ``MiniGrid-<Name>-v0`` (a name that ends in
its own version, e.g. ``MultiRoom-N4-S5-v1``, is used as given); every registered MiniGrid
task works, :data:`NAMES` lists a useful handful.

Observations
    ``image``: the agent's egocentric partial view (``agent_view_size`` tiles, 7 by default,
    agent at the bottom centre facing up), rendered as RGB and box-filtered to 64x64. Cells
    the agent cannot see (behind walls and closed doors) are black, so the pixels carry no
    more than MiniGrid's own symbolic partial view.
    ``vector``: float32 ``(1,)``, 1.0 while the agent carries an object (the paper's
    "picked up an item" flag; the carried object is also drawn under the agent).

    ``cells`` (``obs="symbolic"``, ``env.obs``): the same partial view as uint8 ``(view, view)`` ids
    of :data:`CELL_VOCABULARY`, one per (object, colour, state) that MiniGrid draws (unseen, empty,
    wall, goal, lava, floors, doors open / closed / locked, keys, balls, boxes in every colour,
    "other" for anything else); the agent's own cell holds what it carries, as MiniGrid's own
    symbolic observation does. :func:`draw_cells` draws such a view as the frame would.

Annotation frame ``main``
    The same egocentric view at ``tile_size`` pixels per tile (default 16, so 7x7 tiles are
    112x112); the agent image is this frame resized, so the annotator and the agent see the
    same thing.

Actions
    ``left, right, forward, pickup, drop, toggle`` (:data:`ACTION_NAMES`). MiniGrid's
    ``done`` action does nothing in most tasks, so it is dropped, except in the tasks that
    end on it (GoToDoor, GoToObject). Tasks with a smaller action set (Dynamic-Obstacles:
    left, right, forward) keep theirs.

Interactions (per step, computed from the privileged grid before and after the step)
    ``picked_up``: the agent starts carrying an object. ``dropped``: it stops carrying one.
    ``door_opened``: the door in front of the agent goes from closed to open.
    ``door_unlocked``: that door goes from locked to unlocked (MiniGrid opens it in the same
    step, so ``door_opened`` fires too). ``box_opened``: the box in front of the agent
    disappears without being picked up (toggling a box replaces it by its contents).
    ``goal_reached``: the agent stands on a goal cell.
    ``at_door_with_key``: the agent *arrives* at a locked door with the key that opens it:
    it carries a key and a locked door of the same colour is in one of the four cells next
    to it (the cell it faces is one of them), and that was not so before the step.

Oracle of interestingness
    In the spirit of the paper's Robodesk oracle (Suppl. "Oracle for Interestingness":
    objects in motion, an opened drawer, the end effector at a handle, a solved task), a
    MiniGrid state is interesting when something just happened to an object, when an
    interaction is within reach, or when the task has progressed. ``info["oracle"]`` holds
    these features, each in [0, 1]:

    * ``interaction``: an object changed this step (picked up, dropped, door opened or
      unlocked, box opened) -- the analogue of "an entity is in motion";
    * ``facing_object``: the agent faces a key, ball, box or closed door -- the analogue of
      "the end effector is close to a handle";
    * ``carrying``: the agent carries an object;
    * ``at_door_with_key``: carrying the key next to the locked door it opens (the state,
      not the arrival event);
    * ``door_open``: the fraction of the grid's doors that are open -- "the drawer is open";
    * ``goal_reached``: the agent is on the goal -- "the task is solved".

    It also holds the agent's grid cell ``agent_x`` / ``agent_y`` (as MiniHack's oracle does;
    for coverage maps, not part of the score).

    ``oracle_score`` is the weighted sum with :data:`ORACLE_WEIGHTS`. The weights rank the
    steps of a key-door-goal task in order: at the start the score is at most 0.5 (facing
    an object) unless a door starts open, picking up the key gives >= 2, reaching the door
    with it >= 3, and reaching the goal adds 3.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import minigrid  # noqa: F401 - registers the MiniGrid-* ids with gymnasium
import numpy as np
from minigrid.core.constants import COLOR_NAMES, COLOR_TO_IDX, IDX_TO_COLOR, IDX_TO_OBJECT, OBJECT_TO_IDX
from minigrid.core.grid import Grid
from minigrid.core.world_object import Box, Door, Key, WorldObj
from minigrid.minigrid_env import MiniGridEnv

from sensei.envs.base import AGENT_RES, ContractEnv, contract_info, resize
from sensei.errors import EnvError, did_you_mean

NAMES: tuple[str, ...] = (
    "Empty-5x5",
    "DoorKey-5x5",
    "DoorKey-8x8",
    "KeyCorridorS3R1",
    "KeyCorridorS4R3",
    "MultiRoom-N2-S4",
    "UnlockPickup",
    "BlockedUnlockPickup",
)

ACTION_NAMES: tuple[str, ...] = ("left", "right", "forward", "pickup", "drop", "toggle")
# Tasks whose success is signalled by MiniGrid's ``done`` action, which we keep for them.
_TASKS_ENDING_ON_DONE = frozenset({"GoToDoorEnv", "GoToObjectEnv"})

INTERACTIONS: tuple[str, ...] = (
    "picked_up", "dropped", "door_opened", "door_unlocked", "box_opened", "goal_reached",
    "at_door_with_key",
)
# The interactions that change an object; any of them sets the oracle's ``interaction``.
_OBJECT_EVENTS = ("picked_up", "dropped", "door_opened", "door_unlocked", "box_opened")

ORACLE_WEIGHTS: dict[str, float] = {
    "interaction": 1.0,
    "facing_object": 0.5,
    "carrying": 1.0,
    "at_door_with_key": 2.0,
    "door_open": 1.0,
    "goal_reached": 3.0,
}

_PREFIX, _SUFFIX = "MiniGrid-", "-v0"


def _cell_vocabulary() -> tuple[tuple[int, int, int], ...]:
    """The (object, colour, state) codes that symbolic cells tell apart, in id order."""
    obj, grey, green, red = OBJECT_TO_IDX, COLOR_TO_IDX["grey"], COLOR_TO_IDX["green"], COLOR_TO_IDX["red"]
    colours = [COLOR_TO_IDX[name] for name in COLOR_NAMES]
    codes = [(obj["unseen"], 0, 0), (obj["empty"], 0, 0), (obj["wall"], grey, 0), (obj["goal"], green, 0),
             (obj["lava"], red, 0)]
    codes += [(obj["floor"], c, 0) for c in colours]
    codes += [(obj["door"], c, state) for c in colours for state in (0, 1, 2)]  # open, closed, locked
    codes += [(obj[kind], c, 0) for kind in ("key", "ball", "box") for c in colours]
    return tuple(codes)


#: Symbolic cell ids: index i is the MiniGrid (object, colour, state) code ``CELL_VOCABULARY[i]``; the
#: last id, ``len(CELL_VOCABULARY)``, is "other" (a code not listed, e.g. an object of a custom task).
CELL_VOCABULARY: tuple[tuple[int, int, int], ...] = _cell_vocabulary()
OTHER_CELL = len(CELL_VOCABULARY)
_CODE_TO_CELL = np.full(len(IDX_TO_OBJECT) * len(IDX_TO_COLOR) * 3, OTHER_CELL, np.uint8)
for _id, (_o, _c, _s) in enumerate(CELL_VOCABULARY):
    _CODE_TO_CELL[(_o * len(IDX_TO_COLOR) + _c) * 3 + _s] = _id


def encode_cells(encoded: np.ndarray) -> np.ndarray:
    """MiniGrid's encoded view ``(w, h, 3)`` (object, colour, state; x first) -> cell ids ``(h, w)`` uint8."""
    codes = (encoded[..., 0].astype(np.int64) * len(IDX_TO_COLOR) + encoded[..., 1]) * 3 + encoded[..., 2]
    return _CODE_TO_CELL[np.clip(codes, 0, len(_CODE_TO_CELL) - 1)].T.copy()


def draw_cells(name: str, cells: np.ndarray, tile_size: int = 16) -> np.ndarray:
    """Symbolic cells ``(view, view)`` drawn as the ``main`` frame draws the view (agent bottom centre,
    unseen cells black): uint8 ``(view * tile, view * tile, 3)``; "other" cells are drawn unseen."""
    cells = np.asarray(cells, dtype=np.int64)
    view = cells.shape[0]
    codes = np.zeros((*cells.shape, 3), np.uint8)
    known = cells < OTHER_CELL
    codes[known] = np.asarray(CELL_VOCABULARY, np.uint8)[cells[known]]
    grid, _ = Grid.decode(codes.transpose(1, 0, 2))  # Grid.decode reads (x, y, 3)
    frame = grid.render(tile_size, agent_pos=(view // 2, view - 1), agent_dir=3)
    seen = (cells != 0) & known  # id 0 is "unseen"
    tiles = frame.reshape(view, tile_size, view, tile_size, 3)
    tiles *= seen[:, None, :, None, None]
    return frame
_NEIGHBOURS = ((1, 0), (0, 1), (-1, 0), (0, -1))


def registered_names() -> list[str]:
    """Every registered MiniGrid task as a sensei name (``DoorKey-5x5``, ``MultiRoom-N4-S5-v1``)."""
    names = []
    for env_id in gym.registry:
        if env_id.startswith(_PREFIX):
            name = env_id[len(_PREFIX):]
            names.append(name[: -len(_SUFFIX)] if name.endswith(_SUFFIX) else name)
    return names


def gym_id(name: str) -> str:
    """The gymnasium id of the sensei name ``name``, or an EnvError naming the closest one."""
    for candidate in (f"{_PREFIX}{name}{_SUFFIX}", f"{_PREFIX}{name}"):
        if candidate in gym.registry:
            return candidate
    raise EnvError(f"unknown MiniGrid task {name!r} (no gymnasium id {_PREFIX}{name}{_SUFFIX})"
                   f"{did_you_mean(name, registered_names(), 0.0, 'minigrid:')}")


def make(name: str, max_steps: int | None = None, tile_size: int = 16, obs: str = "pixels",
         **kwargs: Any) -> MiniGridContractEnv:
    """Build ``minigrid:<name>``; ``kwargs`` go to the MiniGrid constructor (e.g. ``agent_view_size``);
    ``obs="symbolic"`` adds ``obs["cells"]``."""
    env_id = gym_id(name)
    if max_steps is not None:
        kwargs["max_steps"] = int(max_steps)
    grid_env = gym.make(env_id, **kwargs).unwrapped
    return MiniGridContractEnv(grid_env, tile_size=tile_size, symbolic=obs == "symbolic")


class MiniGridContractEnv(ContractEnv):
    """A MiniGrid task with egocentric RGB observations, interactions and an oracle."""

    interaction_names = INTERACTIONS
    frame_names = ("main",)

    def __init__(self, grid_env: MiniGridEnv, tile_size: int = 16, symbolic: bool = False):
        if not isinstance(grid_env, MiniGridEnv):
            raise EnvError(f"{type(grid_env).__name__} is not a MiniGrid env")
        #: The underlying MiniGrid env; its grid is the privileged state (read it, do not step it).
        self.grid_env = grid_env
        self.tile_size = int(tile_size)
        num_actions = int(grid_env.action_space.n)
        if type(grid_env).__name__ not in _TASKS_ENDING_ON_DONE:
            num_actions = min(num_actions, len(ACTION_NAMES))
        #: Names of the discrete actions, in index order (MiniGrid's own numbering).
        self.action_names = tuple(grid_env.actions(i).name for i in range(num_actions))
        self.action_space = gym.spaces.Discrete(num_actions)
        spaces = {
            "image": gym.spaces.Box(0, 255, (AGENT_RES, AGENT_RES, 3), np.uint8),
            "vector": gym.spaces.Box(0.0, 1.0, (1,), np.float32),
        }
        self.symbolic = bool(symbolic)
        if self.symbolic:
            view = grid_env.agent_view_size
            spaces["cells"] = gym.spaces.Box(0, OTHER_CELL, (view, view), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        self._cells: np.ndarray | None = None
        self._doors: list[Door] = []
        self._was_at_door_with_key = False

    @property
    def max_steps(self) -> int:
        """Episode length: MiniGrid truncates at this many steps."""
        return int(self.grid_env.max_steps)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.grid_env.reset(seed=seed, options=options)
        # Doors are placed when the grid is generated and never move or appear later.
        self._doors = [obj for obj in self.grid_env.grid.grid if isinstance(obj, Door)]
        self._was_at_door_with_key = self._at_door_with_key()
        interactions = dict.fromkeys(INTERACTIONS, False)
        return self._observe(interactions)

    def step(self, action):
        action = int(action)
        if not 0 <= action < self.action_space.n:
            raise ValueError(f"action {action} is outside {self.action_names}")
        env = self.grid_env
        front_pos = tuple(int(c) for c in env.front_pos)
        front_before = env.grid.get(*front_pos)
        door_was_open = isinstance(front_before, Door) and front_before.is_open
        door_was_locked = isinstance(front_before, Door) and front_before.is_locked
        carrying_before = env.carrying

        _, reward, terminated, truncated, _ = env.step(action)

        carrying = env.carrying
        is_door = isinstance(front_before, Door)
        at_door_with_key = self._at_door_with_key()
        interactions = {
            "picked_up": carrying is not None and carrying is not carrying_before,
            "dropped": carrying_before is not None and carrying is not carrying_before,
            "door_opened": is_door and not door_was_open and front_before.is_open,
            "door_unlocked": is_door and door_was_locked and not front_before.is_locked,
            "box_opened": (isinstance(front_before, Box) and carrying is not front_before
                           and env.grid.get(*front_pos) is not front_before),
            "goal_reached": self._on_goal(),
            "at_door_with_key": at_door_with_key and not self._was_at_door_with_key,
        }
        self._was_at_door_with_key = at_door_with_key
        obs, info = self._observe(interactions)
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray:
        """The annotation frame: the egocentric view at ``tile_size`` px per tile."""
        env = self.grid_env
        view_grid, visible = env.gen_obs_grid()  # (view, view) cells, agent bottom-centre
        view = env.agent_view_size
        if self.symbolic:  # the same view as ids (gen_obs_grid places what the agent carries on its cell)
            self._cells = encode_cells(view_grid.encode(visible))
        frame = view_grid.render(self.tile_size, agent_pos=(view // 2, view - 1), agent_dir=3)
        tile = self.tile_size
        tiles = frame.reshape(view, tile, view, tile, 3)  # (row, y, col, x, rgb)
        tiles *= visible.T[:, None, :, None, None]  # black out the cells the agent cannot see
        return frame  # (view*tile, view*tile, 3)

    def _observe(self, interactions: dict[str, bool]) -> tuple[dict, dict]:
        frame = self.render()
        carrying = self.grid_env.carrying is not None
        oracle = self._oracle(interactions)
        obs = {
            "image": resize(frame, AGENT_RES),
            "vector": np.array([float(carrying)], dtype=np.float32),
        }
        if self.symbolic:
            obs["cells"] = self._cells
        return obs, contract_info(interactions, oracle, oracle_score(oracle), {"main": frame})

    def _oracle(self, interactions: dict[str, bool]) -> dict[str, float]:
        env = self.grid_env
        front = env.grid.get(*env.front_pos)
        facing_object = front is not None and (
            front.can_pickup() or (isinstance(front, Door) and not front.is_open))
        doors_open = sum(door.is_open for door in self._doors)
        return {
            "interaction": float(any(interactions[name] for name in _OBJECT_EVENTS)),
            "facing_object": float(facing_object),
            "carrying": float(env.carrying is not None),
            "at_door_with_key": float(self._at_door_with_key()),
            "door_open": doors_open / len(self._doors) if self._doors else 0.0,
            "goal_reached": float(self._on_goal()),
            "agent_x": float(env.agent_pos[0]),
            "agent_y": float(env.agent_pos[1]),
        }

    def _at_door_with_key(self) -> bool:
        env = self.grid_env
        key = env.carrying
        if not isinstance(key, Key):
            return False
        x, y = env.agent_pos
        for dx, dy in _NEIGHBOURS:
            cell = _cell(env, x + dx, y + dy)
            if isinstance(cell, Door) and cell.is_locked and cell.color == key.color:
                return True
        return False

    def _on_goal(self) -> bool:
        cell = self.grid_env.grid.get(*self.grid_env.agent_pos)
        return cell is not None and cell.type == "goal"


def oracle_score(oracle: dict[str, float]) -> float:
    """The MiniGrid oracle interestingness: ``ORACLE_WEIGHTS``-weighted sum of the features."""
    return float(sum(weight * oracle[name] for name, weight in ORACLE_WEIGHTS.items()))


def _cell(env: MiniGridEnv, x: int, y: int) -> WorldObj | None:
    if 0 <= x < env.width and 0 <= y < env.height:
        return env.grid.get(x, y)
    return None
