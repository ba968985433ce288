"""Point solvers: Basic DIC (a local integer search) or Extended DIC (IC-GN) at given points.

A solver is called as ``solver(index, initial, report)`` with flat grid indices and their
initial parameters and returns ``(params, zncc, status, iterations)`` per point, the
interface of :func:`dicpipe.correlate.seeds.propagate`. Both apply ``--zncc-threshold``:
a point below it is ``LOW_CORRELATION``.

References
----------
D. J. Chen et al., Applied Optics 32 (1993) 1839, doi:10.1364/AO.32.001839 (Basic DIC).
B. Pan, K. Li, W. Tong, Exp. Mech. 53 (2013) 1277, doi:10.1007/s11340-012-9663-5 (IC-GN).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from dicpipe.correlate.zncc import basic_dic
from dicpipe.fields import Status

# Extended DIC: the reference gradients are computed once for the whole image, before the first
# refinement, when the ROI covers at least this fraction of it.
PREPARE_REFERENCE_FRACTION = 0.25

Report = Callable[[int, int], None] | None


class BasicSolver:
    """Basic DIC at points: the integer search of ``local_search_radius`` around the rounded guess.

    The images are the prefiltered ones cropped by the prefilter's ``border`` (the search
    sees only pixels computed from the image itself); ``flat_x, flat_y`` are in the full
    image's coordinates.
    """

    n_params = 2
    extended = False

    def __init__(self, reference: np.ndarray, deformed: np.ndarray, flat_x: np.ndarray, flat_y: np.ndarray, *,
                 border: int, options) -> None:
        height, width = reference.shape
        self.reference = reference[border:height - border, border:width - border]
        self.deformed = deformed[border:height - border, border:width - border]
        self.flat_x, self.flat_y, self.border, self.options = flat_x, flat_y, border, options

    def __call__(self, index: np.ndarray, initial: np.ndarray, report: Report = None):
        options = self.options
        guess = np.rint(initial[:, :2])
        basic = basic_dic(self.reference, self.deformed, self.flat_x[index] - self.border,
                          self.flat_y[index] - self.border, subset_size=options.subset_size,
                          search_radius=options.local_search_radius, zncc_threshold=options.zncc_threshold,
                          guess_x=guess[:, 0], guess_y=guess[:, 1], method=options.search_method, progress=report)
        return np.stack([basic.u, basic.v], axis=1), basic.zncc, basic.status, np.zeros(index.size)

    def prepare_for_propagation(self) -> None:
        """Nothing to prepare for Basic DIC."""


class ExtendedSolver:
    """Extended DIC at points: IC-GN refinement (:func:`dicpipe.correlate.icgn.refine_points`).

    Builds the deformed image's interpolant (without the prefilter's ``border``) and, when
    the ROI covers at least ``PREPARE_REFERENCE_FRACTION`` of the image, the reference
    gradients of the whole image; ``timings`` gets ``interpolant`` and ``reference_gradients``.
    """

    extended = True

    def __init__(self, reference: np.ndarray, deformed: np.ndarray, flat_x: np.ndarray, flat_y: np.ndarray, *,
                 border: int, roi: tuple[int, int, int, int], options, resolved: dict, timings: dict,
                 refiner: Callable | None = None) -> None:
        # IC-GN and its interpolants load OpenCV, SciPy and numba: deferred so that the CLI's
        # --help and usage errors, which import the pipeline, load no numerical library
        from dicpipe.correlate.icgn import IcgnOptions, prepare_reference, refine_points
        from dicpipe.correlate.interp import build_interpolant

        self._prepare_reference, self._refine_points = prepare_reference, refine_points
        # "auto": affine first, then quadratic where the field is curved (autochoice.refine_curved_points)
        shape = "affine" if options.shape_function == "auto" else options.shape_function
        self.icgn_options = IcgnOptions(subset_size=options.subset_size, shape_function=shape,
                                        max_iterations=options.max_iterations, tolerance=resolved["tolerance"])
        self.n_params = self.icgn_options.n_params
        self.reference, self.flat_x, self.flat_y = reference, flat_x, flat_y
        self.zncc_threshold = options.zncc_threshold
        tick = time.perf_counter()
        self.interpolant = build_interpolant(deformed, resolved["interpolation"]).without_border(border)
        timings["interpolant"] = time.perf_counter() - tick
        if refiner is not None:  # e.g. IC-GN in chunks on a cluster (correlate_pair's refiner)
            self._refine_points = refiner(reference, deformed, resolved["interpolation"], border)
        # Propagation refines in many waves: the reference gradients are then computed once
        # for the whole image (PreparedReference) instead of once per call. When the ROI covers
        # most of the image they are computed once here, for the first refinement too (which
        # otherwise computes them over its points' bounding box: the same values to about 1e-9).
        self.prepared = None
        x0, y0, x1, y1 = roi
        if (x1 - x0) * (y1 - y0) >= PREPARE_REFERENCE_FRACTION * reference.size:
            tick = time.perf_counter()
            self.prepared = prepare_reference(reference)
            timings["reference_gradients"] = time.perf_counter() - tick

    @property
    def source(self):
        """What IC-GN refines against: the whole reference's gradients once prepared, else the reference."""
        return self.reference if self.prepared is None else self.prepared

    def __call__(self, index: np.ndarray, initial: np.ndarray, report: Report = None):
        result = self._refine_points(self.source, self.interpolant, self.flat_x[index], self.flat_y[index], initial,
                                     self.icgn_options, progress=report)
        code = np.asarray(result.status, dtype=np.int8).copy()
        code[(code == Status.OK) & ~(result.zncc >= self.zncc_threshold)] = Status.LOW_CORRELATION
        return result.params, result.zncc, code, result.iterations

    def prepare_for_propagation(self) -> None:
        """The whole reference's gradients, once, before the many calls of propagation."""
        if self.prepared is None:
            self.prepared = self._prepare_reference(self.reference)

    def reference_gradients(self):
        """The whole reference's gradients (:class:`~dicpipe.correlate.icgn.PreparedReference`)."""
        return self.prepared if self.prepared is not None else self._prepare_reference(self.reference)
