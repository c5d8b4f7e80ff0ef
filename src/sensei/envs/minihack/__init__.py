"""The paper's MiniHack tasks ``minihack:KeyRoom-S15`` and ``minihack:KeyChest`` (env contract).

Modules: :mod:`~sensei.envs.minihack.levels` lays out levels and finds shortest paths (no NetHack
needed), :mod:`~sensei.envs.minihack.nethack` holds the NLE plumbing, glyph tables and tile
rendering, :mod:`~sensei.envs.minihack.env` the env classes. Only :func:`make` imports NLE.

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
    ``obs["cells"]`` (``obs="symbolic"``, ``env.obs``): the same 5x5 view as uint8 ids of
    ``nethack.CELL_GLYPHS`` (map symbols, key, chest, Tourist; one "other" id), exactly the glyphs
    the frame is drawn from; :func:`draw_cells` draws them back.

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

from typing import TYPE_CHECKING, Any

from sensei.errors import EnvError, did_you_mean

if TYPE_CHECKING:
    from sensei.envs.minihack.env import MiniHackKeyEnv

NAMES: tuple[str, ...] = ("KeyRoom-S15", "KeyChest")


def make(name: str, max_steps: int | None = None, obs: str = "pixels", **kwargs: Any) -> MiniHackKeyEnv:
    """Build ``minihack:<name>`` (one of :data:`NAMES`); ``max_steps`` overrides its length;
    ``obs="symbolic"`` adds ``obs["cells"]``."""
    from sensei.envs.minihack.env import ENVS

    if name not in ENVS:
        raise EnvError(f"unknown MiniHack task {name!r} (known: {', '.join(NAMES)})"
                       f"{did_you_mean(name, NAMES, 0.0, 'minihack:')}")
    if kwargs:
        raise EnvError(f"minihack:{name} takes no option {', '.join(map(repr, kwargs))} "
                       f"(it accepts max_steps)")
    env = ENVS[name](max_steps=max_steps, symbolic=obs == "symbolic")
    env.env_id = f"minihack:{name}"
    return env


def draw_cells(name: str, cells: Any) -> Any:
    """Symbolic cells ``(5, 5)`` drawn as the 80x80 frame draws the view (uint8 ``(80, 80, 3)``)."""
    from sensei.envs.minihack.nethack import cells_to_glyphs, render_view

    return render_view(cells_to_glyphs(cells))
