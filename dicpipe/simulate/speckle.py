"""Speckle geometry of the DISTRESS simulator: one hard disc per square cell.

The specimen's length ``L = 1`` spans the image width, so a length ``f`` (fraction of
``L``) is ``f * width`` pixels. The surface is divided into square cells whose side
is the mean spacing; each cell holds one speckle whose centre is uniform at random
inside it (Hassan, Dyskin & MacNish, DISTRESS simulator). Speckles may overlap. The
cells cover a margin beyond the image so that speckles moving in from outside the
frame appear in the deformed image.

In the deformed state a speckle either keeps its shape and moves with the
displacement of its centre (``rigid``, the paper's hard particles) or becomes the
ellipse given by the local affine map of the field at its centre (``deform``):
``p' = c + u(c) + (I + grad u(c)) (p - c)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dicpipe.errors import ParameterError

# Largest diameter/spacing ratio accepted. With one disc per cell, a diameter of 2 spacings
# already leaves almost no background (the covered share: benchmarks/bench_simulate.py
# --accuracy, line "diameter / spacing 2.0"), and from 2 sqrt(2) on every cell is covered by
# its own disc wherever it falls: no pattern is left.
MAX_SIZE_TO_SPACING = 2.0
# Smallest spacing in pixels (bounds the number of speckles, and so memory and time).
MIN_SPACING_PX = 1.0
# Cells placed at most (image and margin): twice the simulator's largest image (pair.MAX_PIXELS) at
# the smallest spacing (1 px), so that a field whose displacement needs a vast margin is refused
# before the arrays are allocated, not killed for memory.
MAX_CELLS = 200_000_000


@dataclass(frozen=True)
class Speckles:
    """Speckle shapes in pixel coordinates.

    Attributes
    ----------
    x, y : ndarray of float64, shape (n,)
        Centres (px).
    radius : ndarray of float64, shape (n,)
        Radii of the discs in the reference state (px).
    shape : ndarray of float64, shape (n, 2, 2), or None
        None for discs of ``radius``; otherwise each speckle is the ellipse
        ``{(x, y) + shape @ w : |w| <= 1}``.
    """

    x: np.ndarray
    y: np.ndarray
    radius: np.ndarray
    shape: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.x.size)


def check_pattern(*, width: int, speckle_size: float, speckle_spacing: float, size_jitter: float) -> None:
    """Reject a speckle pattern that cannot be drawn; one sentence naming the option.

    Rules: size and spacing positive; spacing at least 1 px; diameter at most 2
    spacings (at 2 the discs leave almost no background, and from ``2 sqrt(2)`` none);
    jitter in [0, 1).
    """
    if not (math.isfinite(speckle_size) and speckle_size > 0):
        msg = f"--speckle-size must be a positive fraction of the specimen length, not {speckle_size:g}."
        raise ParameterError(msg)
    if not (math.isfinite(speckle_spacing) and speckle_spacing > 0):
        msg = f"--speckle-spacing must be a positive fraction of the specimen length, not {speckle_spacing:g}."
        raise ParameterError(msg)
    if speckle_spacing * width < MIN_SPACING_PX:
        msg = (f"--speckle-spacing {speckle_spacing:g} is {speckle_spacing * width:.3g} px at width {width}; "
               f"at least {MIN_SPACING_PX:g} px ({MIN_SPACING_PX / width:.3g}) is needed.")
        raise ParameterError(msg)
    if speckle_size > MAX_SIZE_TO_SPACING * speckle_spacing:
        msg = (f"--speckle-size {speckle_size:g} is more than {MAX_SIZE_TO_SPACING:g} times --speckle-spacing "
               f"{speckle_spacing:g}, so the speckles would cover (almost) the whole surface; use a spacing of at "
               f"least {speckle_size / MAX_SIZE_TO_SPACING:.4g}.")
        raise ParameterError(msg)
    if not (math.isfinite(size_jitter) and 0 <= size_jitter < 1):
        msg = f"--speckle-size-jitter must be in [0, 1) (a relative standard deviation), not {size_jitter:g}."
        raise ParameterError(msg)


def make_speckles(*, width: int, height: int, speckle_size: float, speckle_spacing: float,
                  size_jitter: float = 0.0, margin: float, seed: int) -> Speckles:
    """Place one disc per square cell over the image and a margin around it.

    Parameters
    ----------
    width, height : int
        Image size (px); ``L = 1`` spans ``width`` pixels.
    speckle_size, speckle_spacing : float
        Diameter and cell side, fractions of ``L``.
    size_jitter : float
        Relative standard deviation of the diameter (normal, drawn per speckle;
        diameters are clipped at 0.05 of the nominal one).
    margin : float
        Width (px) of the band beyond the image edges ``[-0.5, width - 0.5]`` and
        ``[-0.5, height - 0.5]`` that the cells also cover.
    seed : int
        Seed (>= 0). Each cell row draws from its own local generator
        ``np.random.default_rng([seed, stream, row, side])``, so a cell's speckle does not
        depend on the margin: the same seed gives the same pattern for every field.

    Returns
    -------
    Speckles
        Discs in reference pixel coordinates, cells in row-major order.
    """
    check_pattern(width=width, speckle_size=speckle_size, speckle_spacing=speckle_spacing, size_jitter=size_jitter)
    spacing_px = speckle_spacing * width
    radius_px = 0.5 * speckle_size * width
    # Cells are anchored at the image's top-left corner (-0.5, -0.5); cell (row, col) covers
    # [-0.5 + col a, -0.5 + (col + 1) a] x [-0.5 + row a, -0.5 + (row + 1) a].
    first_col = math.floor(-margin / spacing_px)
    last_col = math.ceil((width + margin) / spacing_px)
    first_row = math.floor(-margin / spacing_px)
    last_row = math.ceil((height + margin) / spacing_px)
    cells = (last_col - first_col) * (last_row - first_row)
    if cells > MAX_CELLS:
        msg = (f"The speckles must cover a margin of {margin:.0f} px around the {width} x {height} px image, wide "
               f"enough for the field's largest displacement: {cells:,} cells, more than the {MAX_CELLS:,} this "
               f"simulator places; use a field with smaller displacements (--param) or a larger --speckle-spacing.")
        raise ParameterError(msg)
    cols = np.arange(first_col, last_col, dtype=np.int64)
    rows = np.arange(first_row, last_row, dtype=np.int64)
    offsets = np.empty((rows.size, cols.size, 2))
    factors = np.ones((rows.size, cols.size))
    for r, row in enumerate(rows):
        offsets[r] = _row_draws(seed, row, first_col, last_col, stream=0, normal=False)
        if size_jitter > 0:
            draws = _row_draws(seed, row, first_col, last_col, stream=1, normal=True)[:, 0]
            factors[r] = np.maximum(1.0 + size_jitter * draws, 0.05)
    cell_col, cell_row = np.meshgrid(cols.astype(np.float64), rows.astype(np.float64))
    x = -0.5 + (cell_col + offsets[:, :, 0]) * spacing_px
    y = -0.5 + (cell_row + offsets[:, :, 1]) * spacing_px
    return Speckles(x=x.ravel(), y=y.ravel(), radius=(radius_px * factors).ravel())


_ROW_OFFSET = 1 << 40  # keeps negative row indices non-negative for SeedSequence


def _row_draws(seed: int, row: int, first_col: int, last_col: int, *, stream: int, normal: bool) -> np.ndarray:
    """Per-cell random draws of one cell row that do not depend on the margin.

    Columns ``0, 1, 2, ...`` draw in order from ``default_rng([seed, stream, row, 0])``
    and columns ``-1, -2, ...`` from ``default_rng([seed, stream, row, 1])``, so that a
    cell's draw is the same whatever margin (and so whatever field) is simulated.
    """
    out = np.empty((last_col - first_col, 2))
    key = [int(seed), stream, int(row) + _ROW_OFFSET]
    if last_col > 0:
        rng = np.random.default_rng(key + [0])
        count = last_col
        draws = rng.standard_normal((count, 2)) if normal else rng.random((count, 2))
        start = max(first_col, 0)
        out[start - first_col:] = draws[start:]
    if first_col < 0:
        rng = np.random.default_rng(key + [1])
        count = -first_col
        draws = rng.standard_normal((count, 2)) if normal else rng.random((count, 2))
        stop = min(last_col, 0)  # columns first_col .. stop-1 are -count .. stop-1
        negative = draws[::-1]  # row i is column -count + i
        out[: stop - first_col] = negative[: stop - first_col]
    return out


def deformed_speckles(speckles: Speckles, values, *, motion: str) -> Speckles:
    """Move speckles by a field's values at their centres.

    Parameters
    ----------
    speckles : Speckles
        Reference discs.
    values : FieldValues
        The field evaluated at the speckle centres.
    motion : {"rigid", "deform"}
        ``rigid``: each disc keeps its shape (hard particles, the paper).
        ``deform``: each disc becomes the ellipse ``(I + grad u) * radius``.
    """
    x = speckles.x + values.u
    y = speckles.y + values.v
    if motion == "rigid":
        return Speckles(x=x, y=y, radius=speckles.radius.copy())
    if motion != "deform":
        msg = f"--speckle-motion must be rigid or deform, not {motion!r}."
        raise ParameterError(msg)
    gradient = np.empty((x.size, 2, 2))
    gradient[:, 0, 0] = 1.0 + values.dudx
    gradient[:, 0, 1] = values.dudy
    gradient[:, 1, 0] = values.dvdx
    gradient[:, 1, 1] = 1.0 + values.dvdy
    if np.any(np.linalg.det(gradient) <= 0):
        msg = "The field folds the specimen (det(I + grad u) <= 0 at a speckle); reduce its gradients."
        raise ParameterError(msg)
    return Speckles(x=x, y=y, radius=speckles.radius.copy(), shape=gradient * speckles.radius[:, None, None])


def ellipse_shapes(speckles: Speckles) -> np.ndarray:
    """The (n, 2, 2) shape matrices of the speckles (``radius * I`` for discs)."""
    if speckles.shape is not None:
        return speckles.shape
    shape = np.zeros((len(speckles), 2, 2))
    shape[:, 0, 0] = speckles.radius
    shape[:, 1, 1] = speckles.radius
    return shape
