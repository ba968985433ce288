"""``simulate_pair``: a reference and a deformed speckle image with their exact ground truth.

Stages (each its own module): speckle geometry (:mod:`.speckle`), the analytic
displacement field (:mod:`.fields`), area-coverage rendering of both states from the
geometry (:mod:`.render`; no image is warped by interpolation) and the camera
(:mod:`.camera`). The sidecar dict records everything needed to recompute the truth.

References
----------
G. M. Hassan, A. V. Dyskin, C. K. MacNish, "A comparative study of techniques of distant
reconstruction of displacement fields by using DISTRESS simulator" (the simulator, the
cantilever benchmark and ``ss_min``).
"""

from __future__ import annotations

import math
import platform
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Optional

import numpy as np

from dicpipe.errors import ParameterError
from dicpipe.io.sidecar import DENSE_TRUTH_NAME, SIDECAR_NAME  # the sidecar's file names, declared with its format
from dicpipe.settings import SIMULATE, options_dataclass
from dicpipe.simulate.camera import Camera, expose
from dicpipe.simulate.fields import make_field
from dicpipe.simulate.optics import render_blurred
from dicpipe.simulate.presets import resolve_preset
from dicpipe.simulate.render import render_coverage
from dicpipe.simulate.speckle import Speckles, check_pattern, deformed_speckles, make_speckles

ProgressCallback = Callable[[int, int], None]

REFERENCE_NAME = "reference.tif"
DEFORMED_NAME = "deformed.tif"
MOTIONS = SIMULATE["speckle_motion"].choices
MAX_PIXELS = 100_000_000


@options_dataclass(SIMULATE, "speckles")
class SpeckleOptions:
    """The speckle pattern of :func:`simulate_pair`: sizes are fractions of the specimen length ``L``.

    ``size`` and ``spacing`` None take the preset's values, or 0.01 (:mod:`dicpipe.simulate.presets`).
    Fields, defaults and checks: :data:`dicpipe.settings.SIMULATE`.
    """


@dataclass(frozen=True)
class SimulatedPair:
    """A simulated image pair.

    Attributes
    ----------
    reference, deformed : ndarray of uint8 or uint16, shape (height, width)
    sidecar : dict
        The ground-truth sidecar (schema ``dicpipe.truth/1``); the images' checksums
        are filled in when the files are written.
    field : model
        The analytic displacement model (``evaluate(x, y) -> FieldValues``).
    reference_speckles, deformed_speckles : Speckles
        The speckle geometry of both states (pixels).
    truth : dict of str to ndarray, or None
        With ``dense_truth``: float64 ``u, v, dudx, dudy, dvdx, dvdy`` at every pixel centre.
    """

    reference: np.ndarray
    deformed: np.ndarray
    sidecar: dict
    field: Any
    reference_speckles: Speckles
    deformed_speckles: Speckles
    truth: Optional[dict] = None


def minimum_subset_size(*, width: int, height: int, speckle_size: float, speckle_spacing: float) -> float:
    """The paper's minimum recommended subset size ``ss_min = max(image size) (2 r_a - r_d)``.

    ``r_a`` is the mean spacing and ``r_d`` the speckle size, both fractions of the
    specimen length (which spans the width). For ``r_a = r_d = 0.01`` and 2000 px it is
    20 px (the paper rounds up to the odd 21).
    """
    return max(width, height) * (2.0 * speckle_spacing - speckle_size)


def smallest_odd_subset(size: float) -> int:
    """The smallest odd subset side (px, at least 3) not below ``size`` (20 px -> 21, as the paper)."""
    side = max(3, math.ceil(size - 1e-9))
    return side if side % 2 == 1 else side + 1


def dense_truth(field, *, width: int, height: int) -> dict[str, np.ndarray]:
    """The field's ``u, v, dudx, dudy, dvdx, dvdy`` (float64) at every reference pixel centre."""
    columns = np.arange(width, dtype=np.float64)
    arrays = {key: np.empty((height, width)) for key in ("u", "v", "dudx", "dudy", "dvdx", "dvdy")}
    rows_per_chunk = max(1, 1_000_000 // width)
    for start in range(0, height, rows_per_chunk):
        rows = np.arange(start, min(height, start + rows_per_chunk), dtype=np.float64)
        values = field.evaluate(columns[None, :], rows[:, None])
        for key, array in arrays.items():
            array[start:start + rows.size] = getattr(values, key)
    return arrays


def _largest_shift_near(field, *, width: int, height: int, margin: float) -> float:
    """Largest |(u, v)| sampled over the image grown by ``margin`` on every side."""
    xs = np.linspace(-0.5 - margin, width - 0.5 + margin, 97)
    ys = np.linspace(-0.5 - margin, height - 0.5 + margin, 97)
    values = field.evaluate(xs[None, :], ys[:, None])
    largest = float(np.max(np.hypot(values.u, values.v)))
    if not math.isfinite(largest):
        msg = "The field is not finite around the image; check its parameters."
        raise ParameterError(msg)
    return largest


def _place_speckles(field, *, width, height, speckle_size, speckle_spacing, size_jitter, seed, motion,
                    render_margin):
    """Speckles over a margin wide enough that none can move in from beyond it."""
    radius_max = 0.5 * speckle_size * width * (1.0 + 5.0 * size_jitter)
    spacing_px = speckle_spacing * width
    margin = render_margin + 2.0 * radius_max + spacing_px + 2.0
    margin += 1.25 * _largest_shift_near(field, width=width, height=height, margin=margin) + 2.0
    for _attempt in range(8):
        reference = make_speckles(width=width, height=height, speckle_size=speckle_size,
                                  speckle_spacing=speckle_spacing, size_jitter=size_jitter, margin=margin, seed=seed)
        values = field.evaluate(reference.x, reference.y)
        deformed = deformed_speckles(reference, values, motion=motion)
        if not np.all(np.isfinite(deformed.x) & np.isfinite(deformed.y)):
            msg = "The field is not finite at some speckle centres near the image; check its parameters."
            raise ParameterError(msg)
        # Speckles in the outermost ring of cells must stay clear of the rendered region.
        outer = ((reference.x < -0.5 - margin + 1.01 * spacing_px) | (reference.x > width - 0.5 + margin - 1.01 * spacing_px)
                 | (reference.y < -0.5 - margin + 1.01 * spacing_px)
                 | (reference.y > height - 0.5 + margin - 1.01 * spacing_px))
        if deformed.shape is None:
            extent = float(np.max(deformed.radius, initial=0.0))
        else:
            extent = float(np.max(np.linalg.norm(deformed.shape, ord=2, axis=(1, 2)), initial=0.0))
        reach = extent + render_margin + 1.0
        inside = ((deformed.x[outer] > -0.5 - reach) & (deformed.x[outer] < width - 0.5 + reach)
                  & (deformed.y[outer] > -0.5 - reach) & (deformed.y[outer] < height - 0.5 + reach))
        if not np.any(inside):
            return reference, deformed, values, margin
        margin *= 2.0
    msg = "The field moves material from too far outside the image; reduce its displacement."
    raise ParameterError(msg)


def simulate_pair(*, preset: str | None = None, width: int | None = None, height: int | None = None,
                  field: Any = None, field_params: Mapping[str, float | str] | None = None,
                  speckles: SpeckleOptions | None = None, camera: Camera | None = None, seed: int = 0,
                  with_dense_truth: bool = False, progress: Optional[ProgressCallback] = None) -> SimulatedPair:
    """Render a reference and a deformed speckle image and describe their exact truth.

    Parameters
    ----------
    preset : {"paper-500", "paper-1000", "paper-2000"}, optional
        The paper's image sets (size, ``r_a = r_d = 0.01``, cantilever). Options given
        explicitly (not None) override the preset.
    width, height : int, optional
        Image size in px (default 500; height defaults to width). The specimen length
        ``L = 1`` spans the width.
    field : str or model, optional
        A field name for :func:`~dicpipe.simulate.fields.make_field` (default
        ``translation``), or a model built for this image size.
    field_params : mapping, optional
        The field's keys (``--param``).
    speckles : SpeckleOptions, optional
        Speckle diameter and mean centre spacing (fractions of ``L``; default the
        preset's, or 0.01), the relative spread of the diameters, and how the discs move:
        ``rigid``, moved by the displacement of their centres (the paper), or ``deform``,
        mapped to ellipses by the local affine map of the field.
    camera : Camera, optional
        Grey levels, bit depth, optics blur (``continuous``, on the continuous pattern and
        integrated over each pixel, :mod:`~dicpipe.simulate.optics`; or ``discrete``, the
        first, aliased method), noise and the deformed image's lighting change
        (:class:`~dicpipe.simulate.camera.Camera`; default: the ideal camera of the paper).
    seed : int
        Seed (>= 0) of the speckle geometry and of the noise.
    with_dense_truth : bool
        Also return the truth at every pixel centre (:func:`dense_truth`).
    progress : callable, optional
        ``progress(done, total)``.

    Returns
    -------
    SimulatedPair

    Raises
    ------
    ParameterError
        For any option out of range (one sentence naming it).

    Examples
    --------
    >>> pair = simulate_pair(width=64, field="translation", field_params={"u": 0.3},
    ...                      speckles=SpeckleOptions(size=0.08, spacing=0.08), seed=1)
    >>> pair.reference.shape, pair.reference.dtype.name, pair.sidecar["field"]["params"]["u"]
    ((64, 64), 'uint16', 0.3)
    """
    speckles = SpeckleOptions() if speckles is None else speckles
    camera = Camera() if camera is None else camera
    speckle_size_jitter, speckle_motion = speckles.size_jitter, speckles.motion
    given = {"width": width, "height": height, "speckle_size": speckles.size, "speckle_spacing": speckles.spacing,
             "field": field if isinstance(field, (str, type(None))) else "model"}
    options = resolve_preset(preset, given)
    width, height = options["width"], options["height"]
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 8:
            msg = f"Image {name} must be an integer of at least 8 px, not {value!r}."
            raise ParameterError(msg)
    width, height = int(width), int(height)
    if width * height > MAX_PIXELS:
        msg = f"Image size {width} x {height} px is more than the {MAX_PIXELS:,} px this simulator renders."
        raise ParameterError(msg)
    speckle_size, speckle_spacing = float(options["speckle_size"]), float(options["speckle_spacing"])
    SIMULATE["seed"].check(seed)
    check_pattern(width=width, speckle_size=speckle_size, speckle_spacing=speckle_spacing,
                  size_jitter=speckle_size_jitter)
    if isinstance(field, str) or field is None:
        model = make_field(options["field"], field_params or {}, width=width, height=height)
    else:
        model = field
        if field_params:
            msg = "Give either a field model or field parameters, not both."
            raise ParameterError(msg)

    margin = camera.blur_margin()
    reference_speckles, moved_speckles, _, placed_margin = _place_speckles(
        model, width=width, height=height, speckle_size=speckle_size, speckle_spacing=speckle_spacing,
        size_jitter=speckle_size_jitter, seed=int(seed), motion=speckle_motion, render_margin=margin)

    reference, deformed = _render_pair(reference_speckles, moved_speckles, camera, width=width, height=height,
                                       seed=int(seed), progress=progress)
    sidecar = _sidecar(model, camera, width=width, height=height, preset=preset, speckle_size=speckle_size,
                       speckle_spacing=speckle_spacing, size_jitter=speckle_size_jitter, motion=speckle_motion,
                       seed=int(seed), count=len(reference_speckles), margin=placed_margin)
    truth = dense_truth(model, width=width, height=height) if with_dense_truth else None
    return SimulatedPair(reference=reference, deformed=deformed, sidecar=sidecar, field=model,
                         reference_speckles=reference_speckles, deformed_speckles=moved_speckles, truth=truth)


def _render_pair(reference_speckles: Speckles, moved_speckles: Speckles, camera: Camera, *, width: int,
                 height: int, seed: int, progress: Optional[ProgressCallback]) -> tuple[np.ndarray, np.ndarray]:
    """Both images: the speckles' coverage (blurred on the continuous pattern, or not), then the camera."""
    margin = camera.blur_margin()
    total = len(reference_speckles) + len(moved_speckles)

    def stage(offset):
        if progress is None:
            return None
        return lambda done, _total: progress(offset + done, total)

    if camera.continuous_blur:
        def strips(offset, count):
            if progress is None:
                return None
            return lambda done, of: progress(offset + (count * done) // of, total)

        optics = {"width": width, "height": height, "blur_sigma": camera.blur_sigma,
                  "oversample": camera.oversample()}
        coverage_reference = render_blurred(reference_speckles, progress=strips(0, len(reference_speckles)),
                                            **optics)
        coverage_deformed = render_blurred(moved_speckles, progress=strips(len(reference_speckles),
                                                                           len(moved_speckles)), **optics)
    else:
        region = {"width": width + 2 * margin, "height": height + 2 * margin, "x_start": -margin,
                  "y_start": -margin}
        coverage_reference = render_coverage(reference_speckles, progress=stage(0), **region)
        coverage_deformed = render_coverage(moved_speckles, progress=stage(len(reference_speckles)), **region)
    noise = np.random.SeedSequence([seed, 2]).spawn(2)
    reference = expose(coverage_reference, camera, rng=np.random.default_rng(noise[0]), deformed=False)
    deformed = expose(coverage_deformed, camera, rng=np.random.default_rng(noise[1]), deformed=True)
    if progress is not None:
        progress(total, total)
    return reference, deformed


def simulate_from_options(**options) -> SimulatedPair:
    """:func:`simulate_pair` with the pattern and camera named as the options of ``dicpipe simulate``.

    ``simulate_from_options(width=96, speckle_size=0.05, blur_sigma=0.9, seed=4)`` is
    ``simulate_pair(width=96, speckles=SpeckleOptions(size=0.05), camera=Camera(blur_sigma=0.9), seed=4)``:
    the names of :data:`dicpipe.settings.SIMULATE` that go into the
    :class:`SpeckleOptions` and the :class:`~dicpipe.simulate.camera.Camera` (their
    ``into``) make those; every other keyword goes to :func:`simulate_pair` unchanged.
    """
    for group, make in (("speckles", SpeckleOptions), ("camera", Camera)):
        fields = SIMULATE.group(group)
        values = {field: options.pop(setting.name) for field, setting in fields.items() if setting.name in options}
        options[group] = make(**values)
    return simulate_pair(**options)


def _versions() -> dict[str, str]:
    import scipy
    import tifffile

    from dicpipe import __version__

    return {"dicpipe": __version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "tifffile": tifffile.__version__, "python": platform.python_version()}


def _sidecar(model, camera: Camera, *, width, height, preset, speckle_size, speckle_spacing, size_jitter, motion,
             seed, count, margin) -> dict:
    from dicpipe.io.sidecar import SIDECAR_SCHEMA

    versions = _versions()
    field_record: dict[str, Any] = {"name": model.name, "params": dict(model.params)}
    if model.name == "cantilever":
        ratio = model.paper_strain_ratio()
        field_record["beam_to_image"] = (
            "x_b = x_left + x_direction*(x + 0.5)/px_per_mm, y_b = -(y - axis_row)/px_per_mm (mm; beam y up, "
            "image y down); u = magnification*px_per_mm*x_direction*u_b, v = -magnification*px_per_mm*v_b (px)")
        field_record["paper_strain"] = {
            "formula": "exx = -3 P x y/(2 c^3 E), eyy = 3 nu P x y/(2 c^3 E), gxy = -3 P/(4 c G)(1 - y^2/c^2)",
            "truth_gradients": ("exact derivatives of u, v: du/dx = -P x y/(E I), dv/dy = nu P x y/(E I), "
                                "du/dy + dv/dx = -P (c^2 - y^2)/(2 I G)"),
            "paper_over_truth": ratio,
            "note": ("the paper's strain formulas equal the derivatives only when I = 2 c^3/3 (unit thickness); "
                     "the truth's gradients are the derivatives of the u, v that move the speckles"),
        }
    spacing_px = speckle_spacing * width
    return {
        "schema": SIDECAR_SCHEMA,
        "dicpipe_version": versions["dicpipe"],
        "versions": versions,
        "preset": preset,
        "conventions": ("x = column, y = row (down), pixel centre (0, 0); u, v Lagrangian in px: the point at "
                        "(x, y) in the reference is at (x + u, y + v) in the deformed image"),
        "image": {"width": width, "height": height, "bit_depth": camera.bit_depth},
        "field": field_record,
        "speckle": {
            "size": speckle_size, "spacing": speckle_spacing, "size_jitter": size_jitter, "motion": motion,
            "diameter_px": speckle_size * width, "spacing_px": spacing_px,
            "background": camera.background, "speckle": camera.speckle,
            "count": count, "margin_px": margin, "length_px": width,
            "placement": ("one disc per square cell of side spacing_px anchored at (-0.5, -0.5); centre uniform "
                          "in the cell; cell row r draws from numpy default_rng([seed, 0, r + 2**40, side])"),
        },
        "rendering": ("exact area fraction of each pixel covered by the union of the speckles (closed-form "
                      "disc/square areas; exact integration along y with breakpoints where several "
                      "boundaries cut a pixel); both images rendered from the geometry, none interpolated; "
                      "with blur, see camera.blur_description"),
        "camera": camera.to_dict(),
        "seed": seed,
        "ss_min": minimum_subset_size(width=width, height=height, speckle_size=speckle_size,
                                      speckle_spacing=speckle_spacing),
        "ss_min_formula": "max(width, height) * (2 r_a - r_d), r_a = spacing/L, r_d = size/L (the paper)",
        "ss_min_odd": smallest_odd_subset(minimum_subset_size(width=width, height=height, speckle_size=speckle_size,
                                                              speckle_spacing=speckle_spacing)),
        "files": {"reference": {"name": REFERENCE_NAME, "sha256": None},
                  "deformed": {"name": DEFORMED_NAME, "sha256": None}},
    }

