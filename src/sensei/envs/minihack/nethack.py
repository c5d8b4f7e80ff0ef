"""NetHack plumbing for the MiniHack envs: glyph tables, tile rendering, a keystroke-driven level."""

from __future__ import annotations

import os
import shutil
import subprocess
import warnings
from functools import cache

import numpy as np

from sensei.envs.minihack.levels import MOVES
from sensei.errors import EnvError

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # minihack imports the deprecated pkg_resources
    from minihack import MiniHackNavigation
    from minihack.base import HACKDIR, LIB_DIR
    from minihack.tiles import GlyphMapper
from nle import nethack

TILE_PX = 16

#: NetHack's compass directions in :data:`MOVES` order.
COMPASS = (nethack.CompassDirection.N, nethack.CompassDirection.E, nethack.CompassDirection.S,
           nethack.CompassDirection.W, nethack.CompassDirection.NE, nethack.CompassDirection.SE,
           nethack.CompassDirection.SW, nethack.CompassDirection.NW)
#: The keystroke of each (dx, dy) move.
MOVE_KEY = dict(zip(MOVES, (int(c) for c in COMPASS)))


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

#: Symbolic cell ids (``obs="symbolic"``): index i is glyph ``CELL_GLYPHS[i]``: NetHack's map symbols from
#: stone to the ladders (walls, doors, floors, corridors, stairs), the key, the chest and the Tourist; the
#: last id, ``len(CELL_GLYPHS)``, is "other" (any other glyph), drawn as stone.
CELL_GLYPHS: tuple[int, ...] = (*range(nethack.GLYPH_CMAP_OFF, nethack.GLYPH_CMAP_OFF + 27), KEY_GLYPH,
                                CHEST_GLYPH, TOURIST_GLYPH)
OTHER_CELL = len(CELL_GLYPHS)
GLYPH_TO_CELL = np.full(nethack.MAX_GLYPH, OTHER_CELL, np.uint8)
GLYPH_TO_CELL[list(CELL_GLYPHS)] = np.arange(len(CELL_GLYPHS), dtype=np.uint8)
_CELL_TO_GLYPH = np.asarray((*CELL_GLYPHS, STONE_GLYPH), np.int64)


def cells_to_glyphs(cells: np.ndarray) -> np.ndarray:
    """Symbolic cell ids -> the glyphs they stand for ("other" -> stone), for :func:`render_view`."""
    return _CELL_TO_GLYPH[np.clip(np.asarray(cells, np.int64), 0, OTHER_CELL)]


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


class NetHackLevel(MiniHackNavigation):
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
