"""The environment contract every sensei env follows, and the registry of env families.

Contract (checked by ``check_contract`` and the tests):

* An env is a ``gymnasium.Env`` subclassing :class:`ContractEnv`, built by
  ``make_env("family:name")``; :func:`list_envs` tells which families work here. Ids:
  ``minigrid:<Name>`` (without ``MiniGrid-`` and ``-v0``), ``minihack:KeyRoom-S15``,
  ``minihack:KeyChest``, ``crafter:reward``, ``robodesk:<task>`` / ``robodesk:desk``,
  ``pokemon:red``, ``gym:<any registered gymnasium id with rgb_array rendering>``.
* ``observation_space`` is a ``Dict`` with ``image``: uint8 ``(64, 64, 3)`` for the agent
  and optionally ``vector``: float32 ``(D,)`` (e.g. the paper's "picked up an item" flag).
  Families that can (MiniGrid, MiniHack) also give ``cells`` with ``obs="symbolic"``
  (``env.obs``): the egocentric crop as uint8 ``(rows, cols)`` ids of a small vocabulary
  (``high`` = vocabulary size - 1), which the world model then reads instead of ``image``
  (one-hot in, a categorical per cell out); their ``draw_cells(name, cells)`` draws such a
  crop as tiles. ``image`` and the frames are still there for everything that looks.
* The reward returned by ``step`` is the task reward. ``info`` always holds
  - ``interactions``: ``{name: bool}`` for this step, keys exactly ``env.interaction_names``;
  - ``oracle``: ``{name: float}``, the privileged state the env's oracle reads;
  - ``oracle_score``: float, the oracle interestingness of this state (higher = more
    interesting; each family documents its rule);
  - ``frames``: ``{name: uint8 HxWx3}``, the high-resolution annotation frame(s), keys
    exactly ``env.frame_names`` (e.g. ``{"main": 80x80}``);
  - ``task_rewards``: ``{task: float}`` (may be empty) when an env defines several tasks;
  - optionally ``state``: float64 ``(S,)``, the simulator state a family can re-render its
    frames from (e.g. Robodesk's physics state), stored in the replay as ``state``.
  ``reset`` returns an ``info`` with the same keys (interactions all False).
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sensei.errors import EnvError, did_you_mean

AGENT_RES = 64
#: ``env.obs``: what the world model sees; ``symbolic`` adds ``obs["cells"]`` (module docstring).
OBS_MODES = ("pixels", "symbolic")


class ContractEnv(gym.Env):
    """Base class of sensei envs: declares the names the replay and metrics rely on."""

    metadata = {"render_modes": ["rgb_array"]}
    #: Names of the booleans in ``info["interactions"]``, fixed for the env's lifetime.
    interaction_names: tuple[str, ...] = ()
    #: Names of the annotation frames in ``info["frames"]``.
    frame_names: tuple[str, ...] = ("main",)
    #: Names of the tasks in ``info["task_rewards"]``.
    task_names: tuple[str, ...] = ()
    #: The full id this env was made from, e.g. ``minigrid:DoorKey-5x5``.
    env_id: str = ""


@dataclass(frozen=True)
class EnvFamily:
    """One family of envs: where its code lives and which pip extra it needs."""

    name: str
    # Module with ``make(name, **kwargs)`` and ``NAMES`` (the listed ids); it may define
    # ``missing_setup() -> list[str]``, what else a user must provide (e.g. a ROM).
    module: str
    requires: tuple[str, ...]  # importable packages the family needs
    extra: str  # the pip extra that installs them
    description: str
    # Whether ``make(name, obs="symbolic")`` gives ``obs["cells"]`` and the module has ``draw_cells(name, cells)``.
    symbolic: bool = False


FAMILIES: dict[str, EnvFamily] = {
    "minigrid": EnvFamily("minigrid", "sensei.envs.minigrid", ("minigrid",), "minigrid",
                          "MiniGrid tasks, egocentric RGB (cheap CPU stand-in)", symbolic=True),
    "minihack": EnvFamily("minihack", "sensei.envs.minihack", ("minihack", "nle"), "minihack",
                          "MiniHack KeyRoom-S15 and the paper's KeyChest", symbolic=True),
    "crafter": EnvFamily("crafter", "sensei.envs.crafter", ("crafter",), "crafter",
                         "Crafter, achievements as interactions"),
    "robodesk": EnvFamily("robodesk", "sensei.envs.robodesk", ("robodesk", "dm_control", "mujoco"),
                          "robodesk", "Robodesk desk and arm: two side cameras, sparse tasks, the paper's oracle"),
    "pokemon": EnvFamily("pokemon", "sensei.envs.pokemon", ("pyboy",), "pokemon",
                         "Pokemon Red on PyBoy (your own ROM), RAM metrics and PokeGym-style rewards"),
    "gym": EnvFamily("gym", "sensei.envs.gym_generic", (), "",
                     "any registered gymnasium env with rgb_array rendering"),
}


def split_id(env_id: str) -> tuple[str, str]:
    """``"minigrid:DoorKey-5x5"`` -> ``("minigrid", "DoorKey-5x5")`` with a clear error."""
    if ":" not in env_id:
        raise EnvError(
            f"env id {env_id!r} must look like family:name, e.g. minigrid:DoorKey-5x5 "
            f"(families: {', '.join(FAMILIES)}; `sensei envs` lists them)"
        )
    family, name = env_id.split(":", 1)
    if family not in FAMILIES:
        raise EnvError(f"unknown env family {family!r} in {env_id!r} (known: {', '.join(FAMILIES)})"
                       f"{did_you_mean(family, FAMILIES)}")
    return family, name


def missing_requirements(family: str) -> list[str]:
    """Packages of ``family`` that are not installed here (found without importing them: a
    family may have to configure a package, e.g. its GL backend, before it is imported)."""
    return [pkg for pkg in FAMILIES[family].requires if importlib.util.find_spec(pkg) is None]


@dataclass(frozen=True)
class FamilyInfo:
    """One env family as :func:`list_envs` reports it (what ``sensei envs`` shows)."""

    family: str
    description: str
    extra: str  # the pip extra that installs it ("" when it needs none)
    ids: tuple[str, ...]  # its listed ids, ``family:name`` (empty if its module cannot be imported)
    missing: tuple[str, ...]  # what to install or provide before its envs can be built

    @property
    def available(self) -> bool:
        """Whether its envs can be built here."""
        return not self.missing


def list_envs() -> list[FamilyInfo]:
    """Every env family with its listed ids and what is missing here (packages, a ROM, ...)."""
    infos = []
    for family, spec in FAMILIES.items():
        packages = missing_requirements(family)
        missing = [f"pip install 'sensei[{spec.extra}]' ({', '.join(packages)})"] if packages else []
        try:
            module = importlib.import_module(spec.module)
        except ImportError as err:  # the family's packages are absent or broken
            module = None
            if not missing:
                missing.append(f"{family} does not import: {err}")
        if module is not None and not missing and hasattr(module, "missing_setup"):
            missing.extend(module.missing_setup())
        names = getattr(module, "NAMES", ())
        infos.append(FamilyInfo(family, spec.description, spec.extra,
                                tuple(f"{family}:{name}" for name in names), tuple(missing)))
    return infos


def family_module(family: str):
    """Import the family's module, or raise an error naming the pip extra to install."""
    spec = FAMILIES[family]
    missing = missing_requirements(family)
    if missing:
        raise EnvError(
            f"env family {family!r} needs {', '.join(missing)}: pip install 'sensei[{spec.extra}]'"
        )
    return importlib.import_module(spec.module)


def symbolic_families() -> tuple[str, ...]:
    """The env families that can give symbolic observations (``env.obs=symbolic``)."""
    return tuple(name for name, spec in FAMILIES.items() if spec.symbolic)


def make_env(env_id: str, seed: int | None = None, max_steps: int | None = None, obs: str = "pixels",
             **kwargs: Any) -> ContractEnv:
    """Build the env ``family:name``; ``max_steps`` overrides its episode length; ``obs="symbolic"``
    adds ``obs["cells"]`` where the family has them (module docstring)."""
    family, name = split_id(env_id)
    if obs not in OBS_MODES:
        raise EnvError(f"env.obs must be one of {', '.join(OBS_MODES)}, got {obs!r}")
    if obs != "pixels":
        if not FAMILIES[family].symbolic:
            raise EnvError(f"{env_id} has no symbolic observations (env.obs=symbolic works for "
                           f"{', '.join(symbolic_families())})", fix="set env.obs=pixels")
        kwargs["obs"] = obs
    module = family_module(family)
    if max_steps is not None:
        kwargs["max_steps"] = max_steps
    env = module.make(name, **kwargs)
    env.env_id = env_id
    if seed is not None:
        env.reset(seed=seed)
    return env


def env_factory(env_id: str, seed: int | None = None, max_steps: int | None = None, obs: str = "pixels",
                **kwargs: Any) -> Callable[[], ContractEnv]:
    """A picklable zero-argument constructor, for subprocess vector envs."""
    return _Factory(env_id, seed, max_steps, obs, kwargs)


@dataclass
class _Factory:
    env_id: str
    seed: int | None
    max_steps: int | None
    obs: str
    kwargs: dict

    def __call__(self) -> ContractEnv:
        return make_env(self.env_id, self.seed, self.max_steps, self.obs, **self.kwargs)


def draw_cells(env_id: str, cells: np.ndarray) -> np.ndarray:
    """Symbolic crops ``(..., rows, cols)`` of ``env_id`` drawn as uint8 RGB tiles ``(..., H, W, 3)``
    (e.g. a world model's decoded cells, for the open-loop pictures)."""
    family, name = split_id(env_id)
    if not FAMILIES[family].symbolic:
        raise EnvError(f"{env_id} has no symbolic observations to draw")
    module = family_module(family)
    cells = np.asarray(cells)
    flat = cells.reshape(-1, *cells.shape[-2:])
    drawn = np.stack([module.draw_cells(name, crop) for crop in flat])
    return drawn.reshape(*cells.shape[:-2], *drawn.shape[1:])


def resize(image: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """Resize a uint8 HxWx3 image (area/box filter when shrinking, nearest when growing)."""
    from PIL import Image

    hw = (size, size) if isinstance(size, int) else size
    if image.shape[:2] == tuple(hw):
        return np.ascontiguousarray(image, dtype=np.uint8)
    pil = Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8))
    shrinking = hw[0] < image.shape[0]
    pil = pil.resize((hw[1], hw[0]), Image.BOX if shrinking else Image.NEAREST)
    return np.asarray(pil, dtype=np.uint8)


def contract_info(interactions: dict[str, bool], oracle: dict[str, float], oracle_score: float,
                  frames: dict[str, np.ndarray], task_rewards: dict[str, float] | None = None) -> dict[str, Any]:
    """The ``info`` dict every env returns (see the module docstring for its keys)."""
    return {"interactions": interactions, "oracle": oracle, "oracle_score": float(oracle_score),
            "frames": frames, "task_rewards": task_rewards or {}}


def check_contract(env: ContractEnv, obs: dict, info: dict) -> None:
    """Raise ``AssertionError`` naming the first way ``obs``/``info`` break the contract."""
    space = env.observation_space
    assert isinstance(space, gym.spaces.Dict), "observation_space must be a Dict"
    assert "image" in space.spaces, "observation_space needs an 'image' entry"
    image = obs["image"]
    assert image.dtype == np.uint8 and image.shape == (AGENT_RES, AGENT_RES, 3), (
        f"image must be uint8 {(AGENT_RES, AGENT_RES, 3)}, got {image.dtype} {image.shape}")
    if "vector" in space.spaces:
        assert obs["vector"].dtype == np.float32 and obs["vector"].shape == space["vector"].shape
    if "cells" in space.spaces:
        cells, cell_space = obs["cells"], space["cells"]
        assert cells.dtype == np.uint8 and cells.shape == cell_space.shape and cells.ndim == 2, (
            f"cells must be uint8 {cell_space.shape} (rows, cols), got {cells.dtype} {cells.shape}")
        assert int(cells.max()) <= int(cell_space.high.max()), "a cell id is outside the vocabulary"
    assert set(obs) <= set(space.spaces), f"unexpected observation keys {set(obs) - set(space.spaces)}"
    for key in ("interactions", "oracle", "oracle_score", "frames"):
        assert key in info, f"info lacks {key!r}"
    assert set(info["interactions"]) == set(env.interaction_names), (
        f"interactions {sorted(info['interactions'])} != declared {sorted(env.interaction_names)}")
    assert all(isinstance(v, (bool, np.bool_)) for v in info["interactions"].values())
    assert set(info["frames"]) == set(env.frame_names)
    for name, frame in info["frames"].items():
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3, (
            f"frame {name!r} must be uint8 HxWx3, got {frame.dtype} {frame.shape}")
    assert np.isfinite(float(info["oracle_score"]))
