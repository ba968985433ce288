"""Result dataclasses shared by the stages, and the per-point status codes.

Points of interest lie on a regular grid; every per-point array has the grid's
shape ``(n_rows, n_cols)``. Points that could not be measured keep their place
with ``valid = False``, NaN values and a :class:`Status` code saying why
(docs/conventions.md: "Points that could not be measured keep their place").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np


class Status(IntEnum):
    """Why a point of interest is, or is not, valid. Stored as ``status`` (int8)."""

    OK = 0
    OUTSIDE_MASK = 1
    SUBSET_OUTSIDE_IMAGE = 2
    NO_TEXTURE = 3
    LOW_CORRELATION = 4
    PEAK_ON_SEARCH_EDGE = 5
    FIT_NOT_MAXIMUM = 6
    NOT_CONVERGED = 7
    ILL_CONDITIONED = 8
    LEFT_IMAGE = 9
    NO_INITIAL_GUESS = 10


STATUS_DESCRIPTIONS: dict[Status, str] = {
    Status.OK: "measured",
    Status.OUTSIDE_MASK: "the point lies outside the mask, or its subset is mostly outside it",
    Status.SUBSET_OUTSIDE_IMAGE: "the subset around the point does not fit inside the image or ROI",
    Status.NO_TEXTURE: "the reference subset has (almost) no grey-level variation, or only noise that matches nowhere (a background)",
    Status.LOW_CORRELATION: "the best ZNCC is below the threshold",
    Status.PEAK_ON_SEARCH_EDGE: "Basic DIC: the correlation peak lies on the edge of the search window",
    Status.FIT_NOT_MAXIMUM: "Basic DIC: the 3x3 quadratic fit has no maximum near the peak",
    Status.NOT_CONVERGED: "Extended DIC: the iterations did not converge within the limit",
    Status.ILL_CONDITIONED: "Extended DIC: the subset's Hessian is (nearly) singular",
    Status.LEFT_IMAGE: "Extended DIC: the warped subset left the deformed image",
    Status.NO_INITIAL_GUESS: "no initial guess could be found (seed or neighbours failed)",
}

GRADIENT_NAMES = ("dudx", "dudy", "dvdx", "dvdy")
# The second-order terms of Extended DIC's quadratic shape function (1/px).
SECOND_DERIVATIVE_NAMES = ("d2udx2", "d2udxdy", "d2udy2", "d2vdx2", "d2vdxdy", "d2vdy2")
# The model error of the affine shape function subtracted by --curvature-correction (px).
MODEL_ERROR_NAMES = ("model_error_u", "model_error_v")
EXTRA_NAMES = SECOND_DERIVATIVE_NAMES + MODEL_ERROR_NAMES


@dataclass
class DisplacementField:
    """A measured displacement field on a grid of points of interest.

    Attributes
    ----------
    x, y : ndarray of float64, shape (n_rows, n_cols)
        Reference positions of the points (pixels; x = column, y = row).
    u, v : ndarray of float64
        Lagrangian displacement (pixels); NaN where not valid.
    valid : ndarray of bool
    status : ndarray of int8
        :class:`Status` codes.
    zncc : ndarray of float64
        Zero-normalised cross-correlation at the solution (NaN where unknown).
    iterations : ndarray of int16
        Gauss-Newton iterations (0 for Basic DIC).
    gradients : dict of str to ndarray, or None
        ``dudx, dudy, dvdx, dvdy`` for Extended DIC; None for Basic DIC.
    extras : dict of str to ndarray
        Further per-point arrays, by the names of ``EXTRA_NAMES``: the second-order terms
        ``d2udx2, d2udxdy, d2udy2, d2vdx2, d2vdxdy, d2vdy2`` of the quadratic shape
        function, and ``model_error_u, model_error_v``, the estimated model error that
        ``--curvature-correction`` subtracted from u and v. Empty when there are none.
    meta : dict
        Method, options, timings, versions, input checksums (JSON-serialisable).
    """

    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    v: np.ndarray
    valid: np.ndarray
    status: np.ndarray
    zncc: np.ndarray
    iterations: np.ndarray
    gradients: dict[str, np.ndarray] | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.x.shape  # type: ignore[return-value]


@dataclass
class StrainField:
    """Strain on the grid of a displacement field.

    ``exx = dudx``, ``eyy = dvdy``, ``gxy = dudy + dvdx`` (engineering shear) and
    ``exy = gxy / 2`` (tensor shear), small strain, image coordinates.
    """

    x: np.ndarray
    y: np.ndarray
    exx: np.ndarray
    eyy: np.ndarray
    gxy: np.ndarray
    valid: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def exy(self) -> np.ndarray:
        return self.gxy / 2.0
