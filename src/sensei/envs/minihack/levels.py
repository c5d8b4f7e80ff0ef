"""MiniHack level generation without NetHack: des-file text, privileged layouts, shortest paths.

Nothing here imports NLE or MiniHack, so layouts can be generated and checked anywhere; the
layouts are described in the package docstring (:mod:`sensei.envs.minihack`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

KEY_NAME = "The Master Key of Thievery"
UNREACHABLE = 10_000  # bfs_distances of a cell with no path

#: (dx, dy) of each move, in the order N, E, S, W, NE, SE, SW, NW; 4-way tasks use the first four.
MOVES: tuple[tuple[int, int], ...] = ((0, -1), (1, 0), (0, 1), (-1, 0),
                                      (1, -1), (1, 1), (-1, 1), (-1, -1))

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
        dx, dy = MOVES[int(rng.integers(4))]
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
    moves = MOVES if diagonal else MOVES[:4]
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
