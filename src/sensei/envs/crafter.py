"""Crafter under the sensei env contract, with its 22 achievements as interactions.

Ids: ``crafter:reward`` (Crafter's own reward: +1 the first time each achievement is
unlocked in an episode, +-0.1 per health point gained or lost) and ``crafter:noreward``
(task reward always 0, for task-free exploration; interactions and oracle are unchanged).
Episodes end when the player dies (``terminated``) or after ``max_steps`` steps, default
10000 as in Crafter (``truncated``).

Observations and frames
    Crafter renders its 9x9-tile local view (with the inventory in the bottom rows) once
    per step at ``frame_size`` pixels (default 144, i.e. 16 px per tile); that render is the
    annotation frame ``main``, and ``image`` is it box-filtered to 64x64. There is no
    ``vector``: the inventory is already drawn in the image. Actions: Crafter's 17 discrete
    actions (:data:`ACTION_NAMES`).

Interactions
    One per achievement (:data:`INTERACTIONS`, Crafter's 22 names, e.g. ``collect_wood``,
    ``place_table``, ``defeat_zombie``): True on every step where that achievement's count
    increases, not only the first time.

Oracle of interestingness
    A state is interesting when the player has just achieved something, the more so the
    deeper that achievement sits in Crafter's tech tree, and when it holds better tools
    (the analogue of a solved sub-task in the paper's Robodesk oracle). ``info["oracle"]``
    holds the 16 inventory counts (health, food, drink, energy, materials, tools),
    ``achievements_unlocked`` (distinct achievements so far this episode), ``tool_tier``
    (0 none, 1 wood, 2 stone, 3 iron: the best pickaxe or sword held) and
    ``achievement_depth`` (the summed :data:`ACHIEVEMENT_DEPTH` of this step's achievements).
    ``oracle_score = achievement_depth + 0.5 * tool_tier + 0.1 * achievements_unlocked``.
"""

from __future__ import annotations

from typing import Any

import crafter
import crafter.constants
import gymnasium as gym
import numpy as np

from sensei.envs.base import AGENT_RES, ContractEnv, contract_info, resize
from sensei.errors import EnvError

NAMES: tuple[str, ...] = ("reward", "noreward")

ACTION_NAMES: tuple[str, ...] = tuple(crafter.constants.actions)
INTERACTIONS: tuple[str, ...] = tuple(crafter.constants.achievements)
INVENTORY: tuple[str, ...] = tuple(crafter.constants.items)

# Hand-set depth of each achievement in Crafter's tech tree: 1 needs nothing, each level
# needs something from the level below (a table needs wood, a stone pickaxe a table, wood
# and stone, ...), diamond needs an iron pickaxe.
ACHIEVEMENT_DEPTH: dict[str, int] = {
    "collect_drink": 1, "collect_sapling": 1, "collect_wood": 1, "wake_up": 1,
    "eat_cow": 1, "defeat_zombie": 1,
    "place_plant": 2, "place_table": 2,
    "eat_plant": 3, "make_wood_pickaxe": 3, "make_wood_sword": 3, "defeat_skeleton": 3,
    "collect_stone": 4, "collect_coal": 4,
    "place_stone": 5, "place_furnace": 5, "make_stone_pickaxe": 5, "make_stone_sword": 5,
    "collect_iron": 6,
    "make_iron_pickaxe": 7, "make_iron_sword": 7,
    "collect_diamond": 8,
}
_TOOL_TIERS = (("iron_pickaxe", "iron_sword"), ("stone_pickaxe", "stone_sword"),
               ("wood_pickaxe", "wood_sword"))


def make(name: str, max_steps: int | None = None, frame_size: int = 144,
         **kwargs: Any) -> CrafterContractEnv:
    """Build ``crafter:<name>``; ``kwargs`` go to ``crafter.Env`` (e.g. ``area``, ``view``)."""
    if name not in NAMES:
        raise EnvError(f"unknown Crafter env {name!r}: use crafter:reward or crafter:noreward")
    return CrafterContractEnv(reward=name == "reward", max_steps=10000 if max_steps is None else max_steps,
                              frame_size=frame_size, **kwargs)


class CrafterContractEnv(ContractEnv):
    """Crafter's old gym 4-tuple API wrapped as a gymnasium env following the contract."""

    interaction_names = INTERACTIONS
    frame_names = ("main",)
    action_names = ACTION_NAMES

    def __init__(self, reward: bool = True, max_steps: int = 10000, frame_size: int = 144,
                 **kwargs: Any):
        #: The wrapped ``crafter.Env``; its player and world are the privileged state.
        self.crafter_env = crafter.Env(size=(frame_size, frame_size), reward=reward,
                                       length=max_steps, **kwargs)
        self.max_steps = max_steps
        self.action_space = gym.spaces.Discrete(len(ACTION_NAMES))
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (AGENT_RES, AGENT_RES, 3), np.uint8),
        })
        self._achievements: dict[str, int] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            # Crafter seeds episode k's world with hash((seed, k)); restart that count.
            self.crafter_env._seed = int(seed)
            self.crafter_env._episode = 0
        frame = self.crafter_env.reset()
        player = self.crafter_env._player
        self._achievements = dict(player.achievements)
        interactions = dict.fromkeys(INTERACTIONS, False)
        return self._observe(frame, interactions, dict(player.inventory))

    def step(self, action):
        frame, reward, done, info = self.crafter_env.step(int(action))
        achievements = info["achievements"]
        interactions = {name: achievements[name] > self._achievements[name] for name in INTERACTIONS}
        self._achievements = achievements
        terminated = info["discount"] == 0.0  # the player died
        obs, contract_info = self._observe(frame, interactions, info["inventory"])
        return obs, float(reward), terminated, bool(done) and not terminated, contract_info

    def render(self) -> np.ndarray:
        """The annotation frame: the local view at ``frame_size`` px."""
        return self.crafter_env.render()

    def _observe(self, frame: np.ndarray, interactions: dict[str, bool],
                 inventory: dict[str, int]) -> tuple[dict, dict]:
        oracle = {name: float(inventory[name]) for name in INVENTORY}
        oracle["achievements_unlocked"] = float(sum(count > 0 for count in self._achievements.values()))
        oracle["tool_tier"] = float(_tool_tier(inventory))
        oracle["achievement_depth"] = float(sum(
            ACHIEVEMENT_DEPTH[name] for name, happened in interactions.items() if happened))
        return ({"image": resize(frame, AGENT_RES)},
                contract_info(interactions, oracle, oracle_score(oracle), {"main": frame}))


def oracle_score(oracle: dict[str, float]) -> float:
    """The Crafter oracle interestingness (module docstring): depth of what was just achieved plus tools."""
    return oracle["achievement_depth"] + 0.5 * oracle["tool_tier"] + 0.1 * oracle["achievements_unlocked"]


def _tool_tier(inventory: dict[str, int]) -> int:
    for tier, tools in zip((3, 2, 1), _TOOL_TIERS):
        if any(inventory[tool] > 0 for tool in tools):
            return tier
    return 0
