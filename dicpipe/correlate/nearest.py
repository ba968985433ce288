"""The nearest marked grid point within a distance: how Extended DIC's sparse search spreads its guesses."""

from __future__ import annotations

import numpy as np


def nearest_marked(marked: np.ndarray, radius: int) -> np.ndarray:
    """For every grid point, the flat index of the nearest marked point within ``radius``, else -1.

    Distances are Euclidean in grid units; among equally near marked points the one with
    the smallest column, then the smallest row, is taken. These are the indices of
    ``scipy.ndimage.distance_transform_edt(~marked, return_indices=True)`` wherever its
    distance is at most ``radius`` (``tests/unit/test_nearest.py`` compares the two), found
    here by visiting the offsets of the disc in that order, without loading SciPy's ndimage.

    Parameters
    ----------
    marked : ndarray of bool, shape (rows, cols)
    radius : int, >= 0

    Returns
    -------
    ndarray of int64, shape (rows, cols)

    Examples
    --------
    >>> marked = np.zeros((3, 5), bool)
    >>> marked[1, 1] = marked[1, 3] = True
    >>> nearest_marked(marked, 1).tolist()
    [[-1, 6, -1, 8, -1], [6, 6, 6, 8, 8], [-1, 6, -1, 8, -1]]
    """
    rows, cols = marked.shape
    nearest = np.full((rows, cols), -1, dtype=np.int64)
    index = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols)
    offsets = [(dr * dr + dc * dc, dc, dr) for dr in range(-radius, radius + 1)
               for dc in range(-radius, radius + 1) if dr * dr + dc * dc <= radius * radius]
    for _, dc, dr in sorted(offsets):
        # points (r, c) whose neighbour (r + dr, c + dc) lies inside the grid
        r0, r1 = max(0, -dr), min(rows, rows - dr)
        c0, c1 = max(0, -dc), min(cols, cols - dc)
        if r0 >= r1 or c0 >= c1:
            continue
        target = nearest[r0:r1, c0:c1]
        hit = (target < 0) & marked[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        target[hit] = index[r0 + dr:r1 + dr, c0 + dc:c1 + dc][hit]
    return nearest
