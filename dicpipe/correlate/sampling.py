"""Sampling a measured field at other positions: bilinear on its regular grid.

:func:`sample_field` gives an initial guess at new points from a field measured before
(the previous image of a sequence, :mod:`dicpipe.correlate.guesses.initial_field`) and the
increment at the displaced points when a sequence accumulates its increments
(:func:`dicpipe.correlate.sequence.accumulate`).
"""

from __future__ import annotations

import numpy as np

from dicpipe.fields import GRADIENT_NAMES, DisplacementField, Status


def grid_axes(field: DisplacementField) -> tuple[float, float, float, float]:
    """Origin and spacing ``(x0, dx, y0, dy)`` of a field's regular grid."""
    x, y = np.asarray(field.x, float), np.asarray(field.y, float)
    dx = float(x[0, 1] - x[0, 0]) if x.shape[1] > 1 else 1.0
    dy = float(y[1, 0] - y[0, 0]) if y.shape[0] > 1 else 1.0
    return float(x[0, 0]), dx, float(y[0, 0]), dy


def field_params(field: DisplacementField) -> np.ndarray:
    """``[u, v, dudx, dudy, dvdx, dvdy]`` per grid point, shape (n_rows, n_cols, 6).

    Gradients are 0 when the field has none (Basic DIC); NaN wherever ``valid`` is False.
    """
    params = np.zeros(field.u.shape + (6,))
    params[..., 0] = field.u
    params[..., 1] = field.v
    if field.gradients is not None:
        for k, name in enumerate(GRADIENT_NAMES):
            params[..., 2 + k] = field.gradients[name]
    params[~np.asarray(field.valid, bool)] = np.nan
    return params


def sample_field(field: DisplacementField, x: np.ndarray, y: np.ndarray, *, reach: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolate a field bilinearly on its regular grid at positions ``(x, y)``.

    A position that coincides with a grid line uses only the nodes on that line, so a
    node's own value is returned exactly at the node. Where a corner of the position's
    grid cell is invalid, the nearest valid corner within ``reach`` px (in x and in y)
    gives the value by its own first-order shape function,
    ``u = u_node + dudx (x - x_node) + dudy (y - y_node)`` (likewise ``v``): with ``reach``
    = half the subset this stays inside the area that the node's subset measured.

    Parameters
    ----------
    field : DisplacementField
        On a regular grid (as :func:`~dicpipe.correlate.pipeline.correlate_pair` makes).
    x, y : ndarray
        Positions (px), any shape.
    reach : float
        See above; 0 (default) uses only complete cells.

    Returns
    -------
    params : ndarray, shape (K, 6)
        ``[u, v, dudx, dudy, dvdx, dvdy]`` (gradients 0 for a field without them); NaN
        where ``ok`` is False.
    ok : ndarray of bool, shape (K,)
        The position lies inside the grid and every node it needs is valid.
    status : ndarray of int8, shape (K,)
        OK; LEFT_IMAGE outside the grid; else the status of an invalid node it needs.
    """
    x = np.asarray(x, float).ravel()
    y = np.asarray(y, float).ravel()
    n_rows, n_cols = field.shape
    x0, dx, y0, dy = grid_axes(field)
    params = field_params(field).reshape(-1, 6)
    field_status = np.asarray(field.status, np.int8).ravel()
    fx = (x - x0) / dx
    fy = (y - y0) / dy
    finite = np.isfinite(fx) & np.isfinite(fy)
    inside = finite & (fx >= 0) & (fx <= n_cols - 1) & (fy >= 0) & (fy <= n_rows - 1)
    fx = np.where(inside, fx, 0.0)
    fy = np.where(inside, fy, 0.0)
    col0 = np.minimum(np.floor(fx).astype(np.int64), n_cols - 1)
    row0 = np.minimum(np.floor(fy).astype(np.int64), n_rows - 1)
    tx = fx - col0
    ty = fy - row0
    col1 = np.where(tx > 0, np.minimum(col0 + 1, n_cols - 1), col0)
    row1 = np.where(ty > 0, np.minimum(row0 + 1, n_rows - 1), row0)
    corners = [(row0, col0, (1 - tx) * (1 - ty)), (row0, col1, tx * (1 - ty)),
               (row1, col0, (1 - tx) * ty), (row1, col1, tx * ty)]
    result = np.zeros((x.size, 6))
    ok = inside.copy()
    status = np.where(inside, int(Status.OK), int(Status.LEFT_IMAGE)).astype(np.int8)
    for row, col, weight in corners:
        index = row * n_cols + col
        node = params[index]
        node_ok = np.isfinite(node[:, 0])
        bad = ok & ~node_ok
        status[bad] = field_status[index[bad]]
        ok &= node_ok
        result += weight[:, None] * np.where(node_ok[:, None], node, 0.0)
    if reach > 0 and not ok.all():
        # first-order extrapolation from the nearest valid corner whose subset holds the position
        best = np.full(x.size, np.inf)
        best_index = np.full(x.size, -1, np.int64)
        for row, col, _ in corners:
            index = row * n_cols + col
            node_ok = np.isfinite(params[index, 0])
            distance_x = np.abs(x - (x0 + col * dx))
            distance_y = np.abs(y - (y0 + row * dy))
            near = inside & ~ok & node_ok & (distance_x <= reach) & (distance_y <= reach)
            distance = np.hypot(distance_x, distance_y)
            better = near & (distance < best)
            best[better] = distance[better]
            best_index[better] = index[better]
        use = best_index >= 0
        if use.any():
            node = params[best_index[use]]
            offset_x = x[use] - (x0 + (best_index[use] % n_cols) * dx)
            offset_y = y[use] - (y0 + (best_index[use] // n_cols) * dy)
            extrapolated = node.copy()
            extrapolated[:, 0] += node[:, 2] * offset_x + node[:, 3] * offset_y
            extrapolated[:, 1] += node[:, 4] * offset_x + node[:, 5] * offset_y
            result[use] = extrapolated
            ok[use] = True
    status[ok] = Status.OK
    status[~ok & (status == Status.OK)] = Status.NO_INITIAL_GUESS
    result[~ok] = np.nan
    return result, ok, status
