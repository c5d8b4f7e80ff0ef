"""MiniHack level layouts and shortest paths: these need neither NLE nor MiniHack."""

import subprocess
import sys

import numpy as np

from sensei.envs.minihack import levels


def test_keychest_layout_is_key_corridor():
    for seed in range(20):
        level = levels.keychest_level(np.random.default_rng(seed))
        assert level.walls.shape == (10, 10)
        key_col, chest_col = level.key[0] // 3, level.target[0] // 3
        assert {key_col, chest_col} == {0, 2}
        assert level.start[0] // 3 == 1 and level.start[1] // 3 == 1
        # The chest's room has exactly one door, onto the corridor.
        cx, cy = level.target
        room_x, room_y = (cx // 3) * 3, (cy // 3) * 3
        room_doors = [d for d in level.doors
                      if room_x <= d[0] <= room_x + 3 and room_y <= d[1] <= room_y + 3]
        assert len(room_doors) == 1 and room_doors[0][0] in (3, 6)
        # Every room is reachable from the start.
        dist = levels.bfs_distances(level, level.start, diagonal=False)
        floor = ~level.walls
        assert (dist[floor] < levels.UNREACHABLE).all()


def test_keyroom_layout():
    for seed in range(20):
        level = levels.keyroom_level(np.random.default_rng(seed))
        assert level.walls.shape == (17, 17)
        dist = levels.bfs_distances(level, level.start, diagonal=True)
        for pos in (level.key, level.target, level.exit):
            assert dist[pos[1], pos[0]] < levels.UNREACHABLE
        assert len({level.start, level.key, level.exit}) == 3
        # The exit is behind the door: closing the door cuts it off.
        walled = levels.Level(level.des, level.walls.copy(), (), level.start, level.key,
                          level.target, level.exit)
        walled.walls[level.target[1], level.target[0]] = True
        cut_off = levels.bfs_distances(walled, level.start, diagonal=True)
        assert cut_off[level.exit[1], level.exit[0]] == levels.UNREACHABLE


def test_levels_import_without_nle():
    """With ``nle`` and ``minihack`` unimportable, levels (and the family's NAMES) still load and work."""
    script = (
        "import sys\n"
        "sys.modules['nle'] = sys.modules['minihack'] = None\n"
        "import numpy as np\n"
        "from sensei.envs import minihack\n"
        "from sensei.envs.minihack import levels\n"
        "level = levels.keychest_level(np.random.default_rng(0))\n"
        "dist = levels.bfs_distances(level, level.start, diagonal=False)\n"
        "assert dist[level.key[1], level.key[0]] < levels.UNREACHABLE\n"
        "assert 'MAP' in level.des and minihack.NAMES == ('KeyRoom-S15', 'KeyChest')\n"
        "try:\n"
        "    minihack.make('KeyChest')\n"
        "except ImportError:\n"
        "    print('make needs nle')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "make needs nle"
