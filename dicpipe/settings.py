"""Every setting of ``dicpipe correlate`` and ``dicpipe simulate``, each declared once.

A :class:`Setting` holds a setting's name, type, default, range or choices, unit, help
sentence and metavar. From the two registries, :data:`CORRELATE` and :data:`SIMULATE`,
come:

- the command-line options of ``correlate`` and ``simulate``
  (:func:`dicpipe.cli._common.with_settings` writes the typer options: flag, help,
  default and metavar);
- the fields, defaults and checks of :class:`dicpipe.correlate.options.CorrelateOptions`
  (:func:`options_dataclass`) and the defaults and checks of
  :class:`dicpipe.correlate.icgn.IcgnOptions`;
- the defaults and checks of :class:`dicpipe.simulate.camera.Camera` and
  :class:`dicpipe.simulate.pair.SpeckleOptions` (the settings' ``into``);
- the option tables of ``docs/commands/correlate.md`` and ``docs/commands/simulate.md``
  (``python -m dicpipe.settings --write-docs``; ``tests/unit/test_settings.py`` fails
  when the committed pages differ from what this module writes).

:meth:`Registry.check` walks the settings and raises the one-sentence
:class:`~dicpipe.errors.ParameterError` naming the option; the kernels trust values
checked here.

Adding a setting is one entry: append a ``Setting(...)`` to :data:`CORRELATE` (or
:data:`SIMULATE`). Its ``scope`` says where it goes: ``"options"`` (a
``CorrelateOptions`` field and a command-line option, the usual case), ``"library"``
(a ``CorrelateOptions`` field only) or ``"command"`` (a command-line option only, for
the command itself, such as ``--jobs``). The command receives it by name in its
``settings`` dict; ``python -m dicpipe.settings --write-docs`` rewrites the docs table.
For example, a working distance for ``correlate``::

    Setting("working_distance", float, None, unit="mm", minimum=0.0, low_open=True, metavar="MM",
            help="Distance from the lens to the specimen, mm; the result's meta records it. Default: none."),

gives ``--working-distance MM`` with that help, ``CorrelateOptions.working_distance``
(default None) and the sentence ``--working-distance must be a number > 0.0, not -1.0.``. Text that is not a plain
number (``--roi X0,Y0,X1,Y1``) takes a ``parse``; a check of its own a ``validate``; a
rule that joins several settings goes into the registry's ``rules``.

This module imports nothing heavy (no NumPy), so that ``--help`` and a usage error stay
fast (``tests/unit/test_startup.py``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

from dicpipe.choices import FIELD_KEYS
from dicpipe.errors import ParameterError

OPTIONS, LIBRARY, COMMAND = "options", "library", "command"


@dataclasses.dataclass(frozen=True)
class Setting:
    """One setting: what it is, its default, what values it accepts and how it is shown.

    Attributes
    ----------
    name : str
        Python name; the option is ``--name-with-dashes``.
    kind : type
        Type of a checked value: int, float, str, bool, tuple, list or Path.
    default : object
        Default value (None: not given; the help sentence says what that means).
    help : str
        One sentence or two in plain words, for ``--help`` and the docs.
    unit : str
        Unit of the value ("px", "1", ...), "" for none.
    choices : tuple or None
        The allowed values.
    minimum, maximum : float or None
        Inclusive range (``low_open``: the minimum itself is refused).
    odd : bool
        Whole numbers only: the value must be odd.
    optional : bool
        None is accepted (the default of None is always accepted).
    metavar : str or None
        Placeholder shown in ``--help`` (default: from the type).
    scope : {"options", "library", "command"}
        See the module notes.
    parse : callable or None
        Turns the option's text into the value (``--roi 0,0,64,64`` -> a tuple).
    validate : callable or None
        ``validate(value, label)``: a check of its own; raises :class:`ParameterError`.
    flags : tuple of str or None
        typer's option declarations, when not ``--name`` (a short name, an on/off pair).
    into : str or None
        ``"group.field"``: the field of a library dataclass that holds the value
        (``"camera.full_well"``: :class:`dicpipe.simulate.camera.Camera`'s ``full_well``);
        ``"group"`` alone when the field has the setting's name.
    """

    name: str
    kind: type
    default: Any
    help: str
    unit: str = ""
    choices: Optional[tuple] = None
    minimum: Optional[float] = None
    maximum: Optional[float] = None
    low_open: bool = False
    high_open: bool = False
    odd: bool = False
    optional: bool = False
    metavar: Optional[str] = None
    scope: str = OPTIONS
    parse: Optional[Callable[[str], Any]] = None
    validate: Optional[Callable[[Any, str], None]] = None
    flags: Optional[tuple] = None
    into: Optional[str] = None

    @property
    def flag(self) -> str:
        """The option as typed: ``--subset-size``."""
        return "--" + self.name.replace("_", "-")

    @property
    def cli(self) -> bool:
        """Whether the command line has this setting as an option."""
        return self.scope != LIBRARY

    @property
    def field(self) -> bool:
        """Whether this setting is a field of the options dataclass."""
        return self.scope != COMMAND

    def label(self, style: str) -> str:
        return self.flag if style == "flag" else self.name

    def check(self, value, style: str = "flag") -> None:
        """Raise a one-sentence :class:`ParameterError` if ``value`` is not acceptable."""
        label = self.label(style)
        if value is None and (self.optional or self.default is None):
            return
        if self.validate is not None:
            self.validate(value, label)
            return
        if self.choices is not None:
            if value not in self.choices or isinstance(value, bool) != isinstance(self.choices[0], bool):
                listed = _either(self.choices)
                raise ParameterError(f"{label} must be {listed}, not {value!r}.")
            return
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ParameterError(f"{label} must be true or false, not {value!r}.")
        elif self.kind is int:
            self._check_whole(value, label)
        elif self.kind is float:
            self._check_number(value, label)
        elif self.kind is str and not isinstance(value, str):
            raise ParameterError(f"{label} must be text, not {value!r}.")

    def _check_whole(self, value, label: str) -> None:
        whole = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        if self.odd:
            if not whole or value < self.minimum or value % 2 == 0:
                msg = f"{label} must be an odd integer of at least {self.minimum:g} {self.unit}, not {value!r}."
                raise ParameterError(msg.replace("  ", " "))
            return
        if not whole or (self.minimum is not None and value < self.minimum):
            raise ParameterError(f"{label} must be a whole number >= {self.minimum:g}, not {value!r}.")
        if self.maximum is not None and value > self.maximum:
            raise ParameterError(f"{label} must be at most {self.maximum:g}, not {value!r}.")

    def _check_number(self, value, label: str) -> None:
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value))
        if ok and self.minimum is not None:
            ok = value > self.minimum if self.low_open else value >= self.minimum
        if ok and self.maximum is not None:
            ok = value < self.maximum if self.high_open else value <= self.maximum
        if not ok:
            raise ParameterError(f"{label} must be {self.range_text()}, not {value!r}.")

    def range_text(self) -> str:
        """The accepted values in words: ``a number in [0, 1]``."""
        low, high = self.minimum, self.maximum
        if low is None and high is None:
            return "a finite number"
        if high is None:
            return f"a number {'>' if self.low_open else '>='} {low}"
        if low is None:
            return f"a number <= {high}"
        return f"a number in {'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"

    def accepts_text(self) -> str:
        """What the docs table shows as the accepted values."""
        if self.choices is not None:
            return ", ".join(str(choice) for choice in self.choices)
        if self.kind is int:
            if self.odd:
                return f"odd, >= {self.minimum:g}"
            if self.minimum is not None and self.maximum is not None:
                return f"{self.minimum:g} .. {self.maximum:g}"
            return f">= {self.minimum:g}" if self.minimum is not None else "whole number"
        if self.kind is float:
            return self.range_text().replace("a number ", "").replace("a finite number", "any")
        return ""


def _either(choices: tuple) -> str:
    words = [str(choice) for choice in choices]
    if len(words) == 2:
        return f"{words[0]} or {words[1]}"
    return "one of " + ", ".join(words)


class Registry:
    """The settings of one command, in the order ``--help`` shows them."""

    def __init__(self, command: str, settings: tuple[Setting, ...], rules: tuple[Callable, ...] = ()):
        self.command = command
        self.settings = settings
        self.rules = rules
        self._by_name = {setting.name: setting for setting in settings}
        if len(self._by_name) != len(settings):
            raise RuntimeError(f"a setting of {command} is declared twice")

    def __iter__(self) -> Iterator[Setting]:
        return iter(self.settings)

    def __getitem__(self, name: str) -> Setting:
        return self._by_name[name]

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def default(self, name: str):
        return self._by_name[name].default

    def names(self, *, scope: Optional[set] = None) -> list[str]:
        return [s.name for s in self.settings if scope is None or s.scope in scope]

    def check(self, values: dict, *, style: str = "flag") -> None:
        """Check every given value, then the rules that join several settings.

        ``style="name"`` names the settings as in Python (``shape_function``) rather
        than as options (``--shape-function``), for library callers.
        """
        for name, value in values.items():
            if name in self._by_name:
                self._by_name[name].check(value, style)
        if all(setting.name in values for setting in self.settings if setting.field):
            for rule in self.rules:
                rule(values)

    def group(self, name: str) -> dict[str, Setting]:
        """The settings held by the dataclass ``name`` (their ``into``), by field name."""
        fields = {}
        for setting in self.settings:
            if setting.into is not None and setting.into.split(".")[0] == name:
                fields[setting.into.partition(".")[2] or setting.name] = setting
        return fields

    def group_values(self, name: str, values: dict) -> dict:
        """The keyword arguments of the dataclass ``name`` taken from ``values`` (setting name -> value)."""
        return {field: values[setting.name] for field, setting in self.group(name).items()}

    def group_defaults(self, name: str) -> dict:
        """The defaults of the dataclass ``name``'s fields."""
        return {field: setting.default for field, setting in self.group(name).items()}

    def check_group(self, name: str, instance) -> None:
        """Check the fields of ``instance``, a dataclass of the group ``name``."""
        self.check({setting.name: getattr(instance, field) for field, setting in self.group(name).items()})

    def parsed(self, given: dict) -> dict:
        """The values given on the command line, parsed and checked (one sentence if one is wrong)."""
        values = {name: self.parse(name, value) for name, value in given.items()}
        self.check(values)
        return values

    def parse(self, name: str, value):
        """The value of ``--name`` given on the command line, parsed when it is text."""
        setting = self._by_name[name]
        if setting.parse is None or value is None:
            return value
        return setting.parse(value)


# --------------------------------------------------------------------------------------
# parsers of option text (one sentence each when the text does not fit)

def _numbers(option: str, count: int, kind: type) -> Callable[[str], tuple]:
    def parse(text: str) -> tuple:
        parts = [part.strip() for part in str(text).split(",")]
        try:
            values = tuple(kind(part) for part in parts)
        except ValueError:
            values = ()
        if len(values) != count:
            names = "X0,Y0,X1,Y1" if count == 4 else "X,Y"
            what = "whole numbers" if kind is int else "numbers"
            raise ParameterError(f"{option} must be {count} {what} {names} separated by commas, not {text!r}.")
        return values

    return parse


def _parse_tolerance(text: str):
    if text == "paper":
        return text
    try:
        return float(text)
    except ValueError:
        raise ParameterError(f"--tolerance must be a positive number or 'paper', not {text!r}.") from None


def _parse_size(text: str) -> tuple[int, int]:
    """``W`` or ``WxH`` (pixels) -> (width, height)."""
    parts = text.lower().replace(" ", "").split("x")
    try:
        numbers_ = [int(part) for part in parts]
    except ValueError:
        numbers_ = []
    if len(numbers_) not in (1, 2) or min(numbers_) <= 0:
        msg = f"--size must be W or WxH with positive whole pixels (e.g. 500 or 640x480), not {text!r}."
        raise ParameterError(msg)
    return (numbers_[0], numbers_[-1])


def _parse_params(items) -> dict[str, str]:
    params: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ParameterError(f"--param must be KEY=VALUE (e.g. --param u=0.5), not {item!r}.")
        params[key.strip()] = value.strip()
    return params


# --------------------------------------------------------------------------------------
# checks of their own


def _check_tolerance(value, label: str) -> None:
    if isinstance(value, str):
        if value != "paper":
            raise ParameterError(f"{label} must be a positive number of pixels or 'paper', not {value!r}.")
        return
    TOLERANCE._check_number(value, label)


def _parse_prefilter(text: str):
    if str(text).strip().lower() == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        raise ParameterError(f"--prefilter-sigma must be a number of px or 'auto', not {text!r}.") from None


def _check_prefilter(value, label: str) -> None:
    if isinstance(value, str):
        if value != "auto":
            raise ParameterError(f"{label} must be a number of px or 'auto', not {value!r}.")
        return
    PREFILTER_SIGMA._check_number(value, label)


def _check_point(value, label: str) -> None:
    try:
        values = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise ParameterError(f"{label} must be two numbers X,Y, not {value!r}.")


def _check_roi(value, label: str) -> None:
    try:
        ok = len(value) == 4 and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in value)
    except TypeError:
        ok = False
    if not ok:
        raise ParameterError(f"{label} must be 4 whole numbers X0,Y0,X1,Y1, not {value!r}.")


def _curvature_rule(values: dict) -> None:
    # with "auto" the correction takes the affine subset everywhere (dicpipe.correlate.assemble)
    if values["curvature_correction"] and (values["method"] != "extended" or values["shape_function"] == "quadratic"):
        msg = ("--curvature-correction corrects the affine shape function of Extended DIC (it needs the "
               "measured gradients); it does not apply to "
               + ("--method basic." if values["method"] != "extended" else
                  "--shape-function quadratic, which has no such model error."))
        raise ParameterError(msg)


# --------------------------------------------------------------------------------------
# correlate

# The interpolants of the deformed image (dicpipe.correlate.interp describes each one;
# dicpipe.correlate.polish what "auto", the default, does).
INTERPOLATIONS = ("auto", "bspline5-up4", "bspline5-up6", "bspline5-up8", "bspline3", "bspline5", "bspline7", "linear",
                  "cubic")
INITIAL_GUESSES = ("auto", "search", "seeded", "features")

# Extended DIC's convergence tolerance when none is given (dicpipe.correlate.icgn says what
# it measures and where it was chosen).
DEFAULT_TOLERANCE = 1e-3

TOLERANCE = Setting(
    "tolerance", float, None, unit="px", minimum=0.0, maximum=1.0, low_open=True, metavar="PX",
    parse=_parse_tolerance, validate=_check_tolerance,
    help=f"Convergence tolerance of the Gauss-Newton refinement: a number of pixels, or 'paper' for the "
         f"DISTRESS paper's criteria. Default: {DEFAULT_TOLERANCE:g} px.")

PREFILTER_SIGMA = Setting(
    "prefilter_sigma", float, "auto", unit="px", minimum=0.0, maximum=100.0, metavar="PX|auto",
    parse=_parse_prefilter, validate=_check_prefilter,
    help="Gaussian prefilter of both images, px; 0 = off; auto = 1 px where the reference is aliased (its "
         "spectrum near Nyquist, docs/defaults.md), else off.")

_MIN_MASK_FRACTION = 0.9
_FALLBACK_FRACTION = 0.1
_MAX_ITERATIONS = 10_000  # iterations are stored as int16
# The ZNCC a seed must reach after solving when --seed-zncc-threshold is not given: unrelated
# speckle images reach 0.87 (integer) and 0.98 (IC-GN, subset 21) at single points
# (benchmarks/bench_correlate.py --section threshold); dicpipe.correlate.guesses.seeded.SEED_MIN_ZNCC.
DEFAULT_SEED_ZNCC = 0.9

CORRELATE = Registry("correlate", (
    Setting("method", str, "extended", choices=("basic", "extended"), metavar="NAME",
            help="basic (integer search and a quadratic peak fit) or extended (refined by Gauss-Newton)."),
    Setting("subset_size", int, 31, unit="px", minimum=5, odd=True, metavar="PX",
            help="Side of the square subset, odd, px."),
    Setting("step", int, 5, unit="px", minimum=1, metavar="PX", help="Distance between points of interest, px."),
    Setting("roi", tuple, None, metavar="X0,Y0,X1,Y1", parse=_numbers("--roi", 4, int), validate=_check_roi,
            help="Pixel bounds, inclusive-exclusive (columns X0..X1-1, rows Y0..Y1-1); points and their whole "
                 "subsets lie inside. Default: the whole image."),
    Setting("mask", Path, None, scope=COMMAND, metavar="IMAGE",
            help=f"Mask image, same size: non-zero = measure. A point is measured if its centre and at least "
                 f"{_MIN_MASK_FRACTION * 100:g} % of its subset are in the mask."),
    Setting("search_radius", int, 6, unit="px", minimum=1, metavar="PX",
            help="Integer search window -R..R px around zero; larger displacements switch to a seeded search "
                 "automatically."),
    Setting("interpolation", str, "auto", choices=INTERPOLATIONS, metavar="NAME",
            help="Interpolation of the deformed image (Extended DIC): " + ", ".join(INTERPOLATIONS) + ". auto = "
                 "bspline5-up6, then refined again with the exact bspline7 where sampling 256 subsets with it shows "
                 "that the grid, not noise, limits (docs/defaults.md)."),
    PREFILTER_SIGMA,
    Setting("max_iterations", int, 40, minimum=1, maximum=_MAX_ITERATIONS, metavar="N",
            help=f"Gauss-Newton iteration limit per point (at most {_MAX_ITERATIONS}: iterations are stored as "
                 f"16-bit integers)."),
    TOLERANCE,
    Setting("shape_function", str, "auto", choices=("affine", "quadratic", "auto"), metavar="NAME",
            help="affine, quadratic or auto subset shape function (Extended DIC); auto: affine, then quadratic at "
                 "the points whose affine solution is curved beyond its predicted random error and the test's "
                 "own noise, and not across an edge; at the other points the affine model error is subtracted "
                 "where it exceeds twice its own noise, and at the quadratic points the quadratic's (from the "
                 "fourth derivatives) where it exceeds three times (docs/defaults.md). With "
                 "--curvature-correction: affine."),
    Setting("seed_point", tuple, None, unit="px", metavar="X,Y", parse=_numbers("--seed-point", 2, float),
            validate=_check_point,
            help="X,Y of the seed for the seeded search. Default: a well-textured point near the ROI centre."),
    Setting("zncc_threshold", float, 0.8, minimum=-1.0, maximum=1.0, metavar="ZNCC",
            help="Points with a lower ZNCC are flagged LOW_CORRELATION."),  # bench_correlate.py --section threshold
    Setting("seed_zncc_threshold", float, None, minimum=-1.0, maximum=1.0, metavar="ZNCC",
            help="ZNCC a seed of the seeded path must reach after solving (at least --zncc-threshold). "
                 f"Default: {DEFAULT_SEED_ZNCC:g}. Particle (PIV) images correlate less: see the README."),
    Setting("initial_guess", str, "auto", choices=INITIAL_GUESSES, metavar="NAME",
            help=f"auto: search around zero, falling back to seeded when the search fails at more than "
                 f"{_FALLBACK_FRACTION * 100:g} % of the points, and to features when the seeded path leaves more than half of the points "
                 "unsolved; search: only the search; seeded: a global seed search and reliability-guided "
                 "propagation; features: one affine map from matched ORB keypoints (large rotations)."),
    Setting("search_method", str, "auto", choices=("auto", "box", "template"), scope=LIBRARY,
            help="How the integer search is computed (the same numbers; dicpipe.correlate.zncc)."),
    Setting("texture_threshold", float, 0.01, minimum=0.0, maximum=1.0, scope=LIBRARY,
            help="A point is NO_TEXTURE when its subset's grey-level standard deviation is at most this "
                 "fraction of the image's dynamic range."),
    Setting("min_mask_fraction", float, _MIN_MASK_FRACTION, minimum=0.0, maximum=1.0, low_open=True,
            scope=LIBRARY, help="With a mask: the fraction of a subset's pixels that must be in the mask."),
    Setting("fallback_fraction", float, _FALLBACK_FRACTION, minimum=0.0, maximum=1.0, scope=LIBRARY,
            help="auto: the fraction of the points at which the search may fail before the seeded path runs."),
    Setting("local_search_radius", int, 3, unit="px", minimum=1, scope=LIBRARY,
            help="Search radius around a neighbour's displacement during propagation (Basic DIC), px."),
    Setting("search_stride", int, None, minimum=1, scope=LIBRARY,
            help="Extended DIC: the integer search runs at every N-th grid point in x and y; the others start "
                 "from the nearest refined searched point's warp. Default: 5 (1 when fewer than 50 points "
                 "would be searched)."),  # benchmarks/bench_carried_start.py
    Setting("propagation_layers", int, None, minimum=1, scope=LIBRARY,
            help="Rings of grid points solved per propagation wave. Default: 3 for Extended DIC, 1 for "
                 "Basic DIC."),
    Setting("curvature_correction", bool, False, flags=("--curvature-correction/--no-curvature-correction",),
            help="Extended DIC, affine: subtract the shape function's model error on a curved field, "
                 "1/2 (u_xx + u_yy) (S^2 - 1)/12, with the second derivatives fitted to the measured gradients, at "
                 "every point (--shape-function auto does so only where it is significant). For smooth fields in "
                 "low-noise images (with --prefilter-sigma 1 on unblurred synthetic images)."),
    Setting("curvature_window", int, None, unit="px", minimum=1, metavar="PX",
            help="Width (px) of the window the second derivatives are fitted over (at least two steps). "
                 "Default: three subsets."),
    Setting("reference_mode", str, "fixed", scope=COMMAND, metavar="MODE",
            help="Sequences: fixed (each image against REFERENCE), incremental (each against the previous "
                 "image, accumulated back to REFERENCE) or every:N (reference refreshed every N images)."),
    Setting("jobs", int, 1, scope=COMMAND, metavar="N",
            help="Sequences in fixed mode: images measured in N worker processes, each with --threads / N "
                 "threads (at least 1); other modes run in order, since each image depends on the previous "
                 "one."),
    Setting("resume", bool, False, scope=COMMAND, flags=("--resume",),
            help="Sequences in fixed mode: keep the results of an interrupted run that are complete (same "
                 "images and options, by content hash) and measure the others."),
    Setting("reference_index", int, None, scope=COMMAND, flags=("--reference",), minimum=0, metavar="N",
            help="With a video or multi-page TIFF as the only input: the frame that is the reference (0 = first, "
                 "the default); the frames after it are measured."),
    Setting("roi_polygon", str, None, scope=COMMAND, metavar="'X,Y X,Y ...'",
            help="Measure only inside this polygon (at least 3 vertices, px, pixel centres at whole numbers): a "
                 "pixel is in it when its centre is inside or on the boundary."),
    Setting("scheduler", str, None, scope=COMMAND, metavar="local|tcp://HOST:PORT",
            help="Run on a Dask cluster (pip install 'dicpipe[cluster]'; docs/cluster.md): local starts --jobs worker "
                 "processes of --threads threads each, tcp://HOST:PORT uses a running scheduler. Sequences: one task "
                 "per image (fixed, every:N); incremental sequences and single pairs: the points in chunks."),
    Setting("scale", Path, None, scope=COMMAND, metavar="SCALE.json",
            help="Scale from dicpipe calibrate, recorded in the result's meta (export, maps, score and the gauges "
                 "then give lengths in its unit)."),
    Setting("pixel_size", str, None, scope=COMMAND, metavar="LENGTH",
            help="Or the length of one pixel, e.g. 0.0125mm (units mm, um, m, in)."),
    Setting("auto_mask", bool, False, scope=COMMAND, flags=("--auto-mask",),
            help="Find the specimen (textured points whose subsets match in the first deformed image) and mask "
                 "the background; what was masked is reported on stderr and in meta."),
), rules=(_curvature_rule,))


# --------------------------------------------------------------------------------------
# simulate

SIMULATE = Registry("simulate", (
    Setting("preset", str, None, scope=COMMAND, metavar="NAME",
            help="One of the paper's image sets listed below; options given explicitly override it."),
    Setting("size", tuple, None, scope=COMMAND, metavar="W[xH]", parse=_parse_size,
            help="Image size W or WxH in px. Default: 500."),
    Setting("field", str, None, scope=COMMAND, metavar="NAME",
            help="Displacement field: " + ", ".join(FIELD_KEYS) + ". Default: translation."),
    Setting("param", list, None, scope=COMMAND, metavar="KEY=VALUE", parse=_parse_params,
            help="A parameter of the field (repeatable); the keys are listed below."),
    Setting("speckle_size", float, None, scope=COMMAND, minimum=0.0, low_open=True, into="speckles.size",
            metavar="FRACTION", help="Speckle diameter, fraction of L. Default: 0.01."),
    Setting("speckle_spacing", float, None, scope=COMMAND, minimum=0.0, low_open=True, into="speckles.spacing",
            metavar="FRACTION",
            help="Mean speckle centre spacing = cell side, fraction of L, at least size/2 and 1 px. Default: 0.01."),
    Setting("speckle_size_jitter", float, 0.0, scope=COMMAND, minimum=0.0, maximum=1.0, high_open=True,
            into="speckles.size_jitter", metavar="FRACTION",
            help="Relative standard deviation of the diameters."),
    Setting("speckle_motion", str, "rigid", scope=COMMAND, choices=("rigid", "deform"), metavar="NAME",
            into="speckles.motion",
            help="rigid: discs keep their shape and move with their centre (the paper); deform: discs become "
                 "the ellipses of the local affine map."),
    Setting("background", float, 0.1, scope=COMMAND, into="camera", minimum=0.0, maximum=1.0, metavar="FRACTION",
            help="Background grey, fraction of full scale."),
    Setting("speckle_grey", float, 0.9, scope=COMMAND, into="camera.speckle", minimum=0.0, maximum=1.0,
            metavar="FRACTION",
            help="Speckle grey, fraction of full scale (bright on dark by default)."),
    Setting("bit_depth", int, 16, scope=COMMAND, into="camera", choices=(8, 16), metavar="BITS", help="8 or 16."),
    Setting("blur_sigma", float, 0.0, scope=COMMAND, into="camera", unit="px", minimum=0.0, metavar="PX",
            help="Gaussian optics blur sigma, px (0 = none)."),
    Setting("blur_method", str, "continuous", scope=COMMAND, into="camera", choices=("continuous", "discrete"),
            metavar="NAME",
            help="continuous: the PSF acts on the continuous pattern, integrated over each pixel (exact cell "
                 "coverage, f x f cells per pixel); discrete: a Gaussian filter of the pixel-sampled coverage "
                 "(aliased; the first method, for comparison)."),
    Setting("blur_oversample", int, 0, scope=COMMAND, into="camera", minimum=0, maximum=64, metavar="N",
            help="Cells per pixel side of the continuous blur (0 = from sigma: clip(ceil(4/sigma), 8, 32))."),
    Setting("noise_sigma", float, 0.0, scope=COMMAND, into="camera", minimum=0.0, metavar="GREY",
            help="Gaussian read noise sigma, grey levels of the output bit depth."),
    Setting("shot_noise", float, 0.0, scope=COMMAND, into="camera.full_well", minimum=0.0, metavar="ELECTRONS",
            help="Poisson shot noise: full-well electrons at full scale (0 = off)."),
    Setting("brightness", float, 0.0, scope=COMMAND, into="camera", metavar="FRACTION",
            help="Deformed image: add this fraction of full scale."),
    Setting("contrast", float, 1.0, scope=COMMAND, into="camera", minimum=0.0, low_open=True, metavar="FACTOR",
            help="Deformed image: multiply intensities by this factor."),
    Setting("seed", int, 0, scope=COMMAND, minimum=0, metavar="N", help="Random seed of pattern and noise (>= 0)."),
    Setting("dense_truth", bool, False, scope=COMMAND, flags=("--dense-truth",),
            help="Also write truth.npz with the truth at every pixel."),
))

REGISTRIES = {"correlate": CORRELATE, "simulate": SIMULATE}


# --------------------------------------------------------------------------------------
# the options dataclass


def _annotation(setting: Setting) -> str:
    name = {Path: "Path"}.get(setting.kind, setting.kind.__name__)
    return f"{name} | None" if setting.default is None or setting.optional else name


def options_dataclass(registry: Registry, group: Optional[str] = None):
    """Make the decorated class a frozen dataclass of settings of ``registry``, checked when made.

    Without ``group``: the registry's ``options`` and ``library`` settings, under their
    own names (:class:`dicpipe.correlate.options.CorrelateOptions`). With ``group``: the
    settings whose ``into`` names that group, under their field names
    (:class:`dicpipe.simulate.camera.Camera`). The fields, their defaults and the
    Attributes section of the docstring come from the registry; ``__post_init__`` runs
    :meth:`Registry.check`, whose messages name the command-line options.
    """
    if group is None:
        fields = {setting.name: setting for setting in registry if setting.field}
    else:
        fields = registry.group(group)

    def decorate(cls):
        own = dict(cls.__dict__.get("__annotations__", {}))
        cls.__annotations__ = {**{name: _annotation(setting) for name, setting in fields.items()}, **own}
        for name, setting in fields.items():
            setattr(cls, name, setting.default)
        after = getattr(cls, "__post_init__", None)

        def __post_init__(self) -> None:
            registry.check({setting.name: getattr(self, name) for name, setting in fields.items()})
            if after is not None:
                after(self)

        cls.__post_init__ = __post_init__
        lines = ["", "    Attributes", "    ----------"]
        for name, setting in fields.items():
            lines += [f"    {name} : {_annotation(setting)}", f"        {setting.help} (Option {setting.flag}.)"]
        cls.__doc__ = (cls.__doc__ or "").rstrip() + "\n" + "\n".join(lines) + "\n"
        return dataclasses.dataclass(frozen=True)(cls)

    return decorate


# --------------------------------------------------------------------------------------
# the command reference (docs/commands/*.md)

DOCS = Path(__file__).resolve().parent.parent / "docs" / "commands"
BEGIN = "<!-- options: generated by python -m dicpipe.settings --write-docs; do not edit by hand -->"
END = "<!-- end of options -->"


def _default_text(setting: Setting) -> str:
    if setting.default is None:
        return "-"
    if setting.kind is bool:
        return "off" if not setting.default else "on"
    return f"{setting.default:g}" if isinstance(setting.default, float) else str(setting.default)


def markdown_table(registry: Registry) -> str:
    """The table of a command's options, in the order of ``--help``."""
    rows = ["| Option | Value | Default | Accepts | Unit | What it does |", "|---|---|---|---|---|---|"]
    for setting in registry:
        if not setting.cli:
            continue
        flag = (setting.flags or (setting.flag,))[0]
        value = "" if setting.kind is bool else (setting.metavar or "")
        cells = [f"`{flag}`", f"`{value}`" if value else "", _default_text(setting), setting.accepts_text(),
                 setting.unit, setting.help.replace("|", "\\|")]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def page_with_table(text: str, registry: Registry) -> str:
    """``text`` (a docs page) with the part between the markers replaced by the table."""
    if BEGIN not in text or END not in text:
        raise RuntimeError(f"the {registry.command} page has no option markers ({BEGIN} ... {END})")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n\n{markdown_table(registry)}\n{END}{tail}"


def write_docs(folder: Path = DOCS) -> list[Path]:
    """Rewrite the option tables of ``docs/commands/correlate.md`` and ``simulate.md``; the pages changed."""
    changed = []
    for name, registry in REGISTRIES.items():
        path = folder / f"{name}.md"
        text = path.read_text()
        new = page_with_table(text, registry)
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed


def main(argv: list[str]) -> int:
    if argv == ["--write-docs"]:
        for path in write_docs():
            print(path)
        return 0
    if len(argv) == 2 and argv[0] == "--markdown" and argv[1] in REGISTRIES:
        sys.stdout.write(markdown_table(REGISTRIES[argv[1]]))
        return 0
    sys.stderr.write("usage: python -m dicpipe.settings --write-docs | --markdown correlate|simulate\n")
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
