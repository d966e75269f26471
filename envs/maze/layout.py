"""The maze of the Maze env, defined in data, and its parsing.

The map is a grid of unit blocks, ``#`` solid and ``.`` free, written as text with north
at the top. It is a 12 x 12 cell maze (25 x 25 blocks: cells on odd rows and columns,
walls between them) made from a depth-first-search tree, then opened into five rooms and
a few extra passages so that there are loops, rooms and many dead ends. World coordinates
put block ``(i, j)`` at ``x in [i, i + 1]``, ``y in [j, j + 1]``, with ``j`` counted from
the bottom (south) row of the text.
"""

from __future__ import annotations

from collections import deque

import numpy as np

MAZE_12X12 = """
#########################
#.#...............#.....#
#.###.#######.....#.#.#.#
#...#.......#.......#.#.#
###.#####.#.#.....###.#.#
#...#.......#.......#.#.#
#.#.###.#######.###.#.#.#
#.....#.#.....#.#.......#
#####.#.###.#.#.###.....#
#.....#.....#...#.......#
#...#####.#######.#.###.#
#...#.....#.......#.#...#
#.#########.###.###.#.#.#
#.....#.....#.#...#...#.#
#####.#.....#.#.#.#####.#
#...#.#.....#...#.......#
#.#.#.#.....#.#####.#####
#.#.#.......#...#.......#
#.#############.#######.#
#.....#.#.....#.........#
#.#.#.#.#.#.#####.....#.#
#.#.#...#.#...........#.#
#.#.#####.#######.....#.#
#.#.............#.......#
#########################
"""

# A smaller 8 x 8 cell maze (17 x 17 blocks) with loops and dead ends, for a shorter horizon.
MAZE_8X8 = """
#################
#.......#.......#
#.#####.#.###.#.#
#.#...#...#...#.#
#.#.#.#####.###.#
#...#.....#.....#
###.#####.#.#####
#.......#.#.....#
#.#####.#.#####.#
#.#.........#...#
#.#.#######.#.###
#...#.....#.#...#
#####.###.#.###.#
#.....#.......#.#
#.#####.#####.#.#
#.......#.......#
#################
"""
LAYOUTS = {"12x12": MAZE_12X12, "8x8": MAZE_8X8}


def parse_layout(text: str) -> np.ndarray:
    """Parse a map text into ``walls: [W, H] bool`` indexed ``walls[x, y]``, y up.

    Raises ``ValueError`` for ragged rows, unknown characters, an open border or free
    blocks that cannot reach each other (every goal must be reachable from every spawn).
    """
    rows = [row.strip() for row in text.strip().splitlines() if row.strip()]
    if not rows:
        raise ValueError("maze layout: empty text")
    width = len(rows[0])
    if any(len(row) != width for row in rows):
        raise ValueError("maze layout: rows have different lengths")
    bad = set("".join(rows)) - {"#", "."}
    if bad:
        raise ValueError(f"maze layout: unknown characters {sorted(bad)} (use '#' and '.')")
    grid = np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)  # [H, W], north first
    if not (grid[0].all() and grid[-1].all() and grid[:, 0].all() and grid[:, -1].all()):
        raise ValueError("maze layout: the border must be walls")
    walls = np.ascontiguousarray(grid[::-1].T)  # [W, H]: x first, y up
    if not _connected(~walls):
        raise ValueError("maze layout: free blocks are not all connected")
    return walls


def _connected(free: np.ndarray) -> bool:
    cells = np.argwhere(free)
    if len(cells) == 0:
        return False
    seen = np.zeros_like(free)
    start = tuple(cells[0])
    seen[start] = True
    queue = deque([start])
    while queue:
        i, j = queue.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (i + di, j + dj)
            if free[n] and not seen[n]:
                seen[n] = True
                queue.append(n)
    return bool(seen.sum() == free.sum())
