"""Analytic displacement fields with exact gradients: the ground truth of ``simulate``.

Every model maps reference pixel coordinates ``(x, y)`` (x = column, y = row down,
pixel centre (0, 0); docs/conventions.md) to the Lagrangian displacement ``(u, v)`` in
pixels and its four exact gradients ``dudx, dudy, dvdx, dvdy`` in image
coordinates. A model has a ``name``, a ``params`` dict holding its *fully resolved*
parameters (JSON-serialisable) and ``evaluate(x, y)``. :func:`make_field` builds a
model from a name and a mapping of options, resolving defaults (some depend on the
image size) and rejecting unknown fields or keys; ``make_field(m.name, m.params,
width=..., height=...)`` rebuilds the same model exactly.

Models: ``translation``, ``affine``, ``rotation``, ``sinusoid``, ``expression``
(user formulas parsed with :mod:`ast` into a whitelist, gradients by complex-step
differentiation) and ``cantilever`` (the end-loaded cantilever of Timoshenko &
Goodier used in the DISTRESS study).

References
----------
S. P. Timoshenko, J. N. Goodier, *Theory of Elasticity*, 3rd ed., McGraw-Hill, 1970, sec. 21
("Bending of a cantilever loaded at the end").
G. M. Hassan, A. V. Dyskin, C. K. MacNish, "A comparative study of techniques of distant
reconstruction of displacement fields by using DISTRESS simulator" (eq. for u, v and strain).
J. R. R. A. Martins, P. Sturdza, J. J. Alonso, "The complex-step derivative approximation",
ACM Trans. Math. Softw. 29 (2003) 245-262, doi:10.1145/838250.838251.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from dicpipe.choices import FIELD_KEYS
from dicpipe.errors import ParameterError

__all__ = [
    "FIELD_KEYS",
    "FieldValues",
    "FIELD_NAMES",
    "make_field",
    "TranslationField",
    "AffineField",
    "RotationField",
    "SinusoidField",
    "ExpressionField",
    "CantileverField",
]


@dataclass(frozen=True)
class FieldValues:
    """Displacement and its gradients at a set of reference points.

    Attributes
    ----------
    u, v : ndarray of float64
        Lagrangian displacement in pixels: the material point at ``(x, y)`` is at
        ``(x + u, y + v)`` in the deformed image.
    dudx, dudy, dvdx, dvdy : ndarray of float64
        Exact displacement gradients in image coordinates (dimensionless).
    """

    u: np.ndarray
    v: np.ndarray
    dudx: np.ndarray
    dudy: np.ndarray
    dvdx: np.ndarray
    dvdy: np.ndarray

    def exx(self) -> np.ndarray:
        """Small normal strain along x, ``dudx``."""
        return self.dudx

    def eyy(self) -> np.ndarray:
        """Small normal strain along y, ``dvdy``."""
        return self.dvdy

    def gxy(self) -> np.ndarray:
        """Engineering shear strain, ``dudy + dvdx`` (the paper's gamma_xy)."""
        return self.dudy + self.dvdx


def _as_arrays(x, y) -> tuple[np.ndarray, np.ndarray]:
    x_arr, y_arr = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    return x_arr, y_arr


def _constant(value: float, like: np.ndarray) -> np.ndarray:
    return np.full(like.shape, float(value), dtype=np.float64)


# Key tables (field name -> key -> "description, unit, default") live in dicpipe.choices,
# which the command line's --help reads without loading NumPy.

FIELD_NAMES = tuple(FIELD_KEYS)


def _unknown_field(name: str) -> ParameterError:
    valid = ", ".join(FIELD_NAMES)
    return ParameterError(f"Unknown field {name!r}; choose one of {valid}.")


def _check_keys(name: str, params: Mapping[str, Any]) -> None:
    valid = FIELD_KEYS[name]
    unknown = [key for key in params if key not in valid]
    if unknown:
        msg = (f"Unknown key {unknown[0]!r} for field {name!r}; valid keys are "
               f"{', '.join(valid)}.")
        raise ParameterError(msg)


def _number(name: str, key: str, params: Mapping[str, Any], default: float) -> float:
    if key not in params or params[key] is None:
        return float(default)
    value = params[key]
    if isinstance(value, bool):
        msg = f"Field {name!r} key {key!r} must be a number, not {value!r}."
        raise ParameterError(msg)
    try:
        number = float(value)
    except (TypeError, ValueError):
        msg = f"Field {name!r} key {key!r} must be a number, not {value!r}."
        raise ParameterError(msg) from None
    if not math.isfinite(number):
        msg = f"Field {name!r} key {key!r} must be finite, not {value!r}."
        raise ParameterError(msg)
    return number


def _rotation_matrix(angle_degrees: float) -> np.ndarray:
    theta = math.radians(angle_degrees)
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


class _LinearField:
    """A field ``(u, v) = H (p - p0) + t`` with a constant gradient matrix ``H``."""

    name = ""
    params: dict

    def _linear(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError  # pragma: no cover - every subclass defines it

    def evaluate(self, x, y) -> FieldValues:
        """Displacement and gradients at reference points ``(x, y)`` in pixels."""
        x, y = _as_arrays(x, y)
        gradient, centre, shift = self._linear()
        dx = x - centre[0]
        dy = y - centre[1]
        u = gradient[0, 0] * dx + gradient[0, 1] * dy + shift[0]
        v = gradient[1, 0] * dx + gradient[1, 1] * dy + shift[1]
        return FieldValues(u=u, v=v, dudx=_constant(gradient[0, 0], x), dudy=_constant(gradient[0, 1], x),
                           dvdx=_constant(gradient[1, 0], x), dvdy=_constant(gradient[1, 1], x))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params})"


class TranslationField(_LinearField):
    """Rigid translation: ``u, v`` constant (pixels)."""

    name = "translation"

    def __init__(self, *, u: float, v: float) -> None:
        self.params = {"u": float(u), "v": float(v)}

    def _linear(self):
        return np.zeros((2, 2)), np.zeros(2), np.array([self.params["u"], self.params["v"]])


class AffineField(_LinearField):
    """Uniform strain then a finite rotation about a fixed centre.

    ``p' = p0 + R(rotation) (I + S) (p - p0)`` with the symmetric small-strain
    tensor ``S = [[exx, gxy/2], [gxy/2, eyy]]``, so that ``u = (R (I + S) - I)(p - p0)``
    and the gradient is the constant matrix ``R (I + S) - I``. With ``rotation = 0``,
    ``dudx = exx``, ``dvdy = eyy`` and ``dudy + dvdx = gxy`` exactly.
    """

    name = "affine"

    def __init__(self, *, exx: float, eyy: float, gxy: float, rotation: float, x0: float, y0: float) -> None:
        self.params = {"exx": float(exx), "eyy": float(eyy), "gxy": float(gxy), "rotation": float(rotation),
                       "x0": float(x0), "y0": float(y0)}

    def _linear(self):
        p = self.params
        strain = np.array([[1.0 + p["exx"], p["gxy"] / 2.0], [p["gxy"] / 2.0, 1.0 + p["eyy"]]])
        gradient = _rotation_matrix(p["rotation"]) @ strain - np.eye(2)
        return gradient, np.array([p["x0"], p["y0"]]), np.zeros(2)


class RotationField(_LinearField):
    """Exact finite rigid rotation ``p' = p0 + R(angle)(p - p0)``.

    With y pointing down, a positive angle turns +x towards +y (clockwise on screen).
    """

    name = "rotation"

    def __init__(self, *, angle: float, x0: float, y0: float) -> None:
        self.params = {"angle": float(angle), "x0": float(x0), "y0": float(y0)}

    def _linear(self):
        p = self.params
        return _rotation_matrix(p["angle"]) - np.eye(2), np.array([p["x0"], p["y0"]]), np.zeros(2)


class SinusoidField:
    """One displacement component varying as a sine wave (DIC Challenge style).

    ``w(x, y) = amplitude * sin(2 pi (x cos(angle) + y sin(angle)) / period + phase)``,
    where ``w`` is ``u`` or ``v`` (``component``) and the other component is zero.
    """

    name = "sinusoid"

    def __init__(self, *, amplitude: float, period: float, angle: float, component: str, phase: float) -> None:
        self.params = {"amplitude": float(amplitude), "period": float(period), "angle": float(angle),
                       "component": str(component), "phase": float(phase)}

    def evaluate(self, x, y) -> FieldValues:
        """Displacement and gradients at reference points ``(x, y)`` in pixels."""
        x, y = _as_arrays(x, y)
        p = self.params
        theta = math.radians(p["angle"])
        wave_x = 2.0 * math.pi * math.cos(theta) / p["period"]
        wave_y = 2.0 * math.pi * math.sin(theta) / p["period"]
        argument = wave_x * x + wave_y * y + math.radians(p["phase"])
        moving = p["amplitude"] * np.sin(argument)
        slope = p["amplitude"] * np.cos(argument)
        zero = np.zeros_like(x)
        if p["component"] == "u":
            return FieldValues(u=moving, v=zero, dudx=slope * wave_x, dudy=slope * wave_y,
                               dvdx=zero.copy(), dvdy=zero.copy())
        return FieldValues(u=zero, v=moving, dudx=zero.copy(), dudy=zero.copy(),
                           dvdx=slope * wave_x, dvdy=slope * wave_y)

    def __repr__(self) -> str:
        return f"SinusoidField({self.params})"


# --------------------------------------------------------------------------------------
# Safe expressions


_FUNCTIONS: dict[str, Callable] = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "arcsin": np.arcsin, "arccos": np.arccos,
    "arctan": np.arctan, "asin": np.arcsin, "acos": np.arccos, "atan": np.arctan,
    "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh, "exp": np.exp, "log": np.log,
    "log10": np.log10, "sqrt": np.sqrt,
}
_CONSTANTS = {"pi": math.pi, "e": math.e}
_BINARY = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide,
           ast.Pow: np.power}
_UNARY = {ast.UAdd: np.positive, ast.USub: np.negative}

# Complex step: f'(x) = Im f(x + i h) / h, exact to rounding for analytic f (Martins et al. 2003).
_COMPLEX_STEP = 1e-30


# Limits of a formula, checked before it is parsed or built (a recursive build of a deeper tree
# would exhaust Python's stack).
MAX_EXPRESSION_LENGTH = 2000
MAX_EXPRESSION_DEPTH = 100


def _depth(tree: ast.AST) -> int:
    """The nesting depth of an expression tree (terms, calls, operations), without recursion."""
    deepest = 0
    pending = [(tree.body if isinstance(tree, ast.Expression) else tree, 1)]
    while pending:
        node, depth = pending.pop()
        deepest = max(deepest, depth)
        pending.extend((child, depth + 1) for child in ast.iter_child_nodes(node) if isinstance(child, ast.expr))
    return deepest


def _compile_expression(text: str, key: str) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Parse ``text`` into a function of (x, y) built only from whitelisted nodes."""
    if len(text) > MAX_EXPRESSION_LENGTH:
        msg = (f"Field 'expression' key {key!r}: the formula has {len(text)} characters, more than the "
               f"{MAX_EXPRESSION_LENGTH} accepted; write it shorter.")
        raise ParameterError(msg)
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, RecursionError, MemoryError):
        msg = f"Field 'expression' key {key!r}: {text[:80]!r} is not a valid formula."
        raise ParameterError(msg) from None
    depth = _depth(tree)
    if depth > MAX_EXPRESSION_DEPTH:
        msg = (f"Field 'expression' key {key!r}: the formula nests {depth} levels deep (a chain of n terms "
               f"is n levels), more than the {MAX_EXPRESSION_DEPTH} accepted; write it shorter.")
        raise ParameterError(msg)

    allowed = ", ".join(sorted(_FUNCTIONS))

    def build(node: ast.AST) -> Callable:
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
                and not isinstance(node.value, bool):
            try:
                value = float(node.value)
            except OverflowError:
                msg = f"Field 'expression' key {key!r}: the number {str(node.value)[:20]}... is too large."
                raise ParameterError(msg) from None
            return lambda x, y: value
        if isinstance(node, ast.Name):
            if node.id == "x":
                return lambda x, y: x
            if node.id == "y":
                return lambda x, y: y
            if node.id in _CONSTANTS:
                value = _CONSTANTS[node.id]
                return lambda x, y: value
            msg = (f"Field 'expression' key {key!r}: unknown name {node.id!r}; use x, y, pi, e "
                   f"and the functions {allowed}.")
            raise ParameterError(msg)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            op = _BINARY[type(node.op)]
            left, right = build(node.left), build(node.right)
            return lambda x, y: op(left(x, y), right(x, y))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            op = _UNARY[type(node.op)]
            operand = build(node.operand)
            return lambda x, y: op(operand(x, y))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords \
                and len(node.args) == 1 and node.func.id in _FUNCTIONS:
            function = _FUNCTIONS[node.func.id]
            argument = build(node.args[0])
            return lambda x, y: function(argument(x, y))
        msg = (f"Field 'expression' key {key!r}: {ast.unparse(node)!r} is not allowed; use numbers, x, y, "
               f"pi, e, + - * / ** and the functions {allowed} (one argument each).")
        raise ParameterError(msg)

    return build(tree)


class ExpressionField:
    """User formulas ``u(x, y)``, ``v(x, y)`` in pixels, with complex-step gradients.

    The formulas are parsed by :mod:`ast` and only numbers, ``x``, ``y``, ``pi``,
    ``e``, the operators ``+ - * / **`` and one-argument NumPy functions
    (``sin cos tan arcsin arccos arctan sinh cosh tanh exp log log10 sqrt``) are
    accepted; nothing is passed to :func:`eval`. Gradients are taken by the complex
    step ``df/dx = Im f(x + i h, y) / h`` with ``h = 1e-30``, which has no subtractive
    cancellation and is exact to rounding for analytic formulas (Martins et al.,
    2003, doi:10.1145/838250.838251). Functions that are not analytic (``abs``,
    ``min``, ``max``) are excluded for that reason. Where a formula has no real value
    (``sqrt`` or ``log`` of a negative number) the values are NaN; :func:`make_field`
    rejects a formula that is not real and finite on the image.
    """

    name = "expression"

    def __init__(self, *, u: str, v: str) -> None:
        self.params = {"u": str(u), "v": str(v)}
        self._u = _compile_expression(self.params["u"], "u")
        self._v = _compile_expression(self.params["v"], "v")

    def evaluate(self, x, y) -> FieldValues:
        """Displacement and gradients at reference points ``(x, y)`` in pixels."""
        x, y = _as_arrays(x, y)
        step = 1j * _COMPLEX_STEP
        results = {}
        with np.errstate(all="ignore"):
            for name, function in (("u", self._u), ("v", self._v)):
                complex_value = np.asarray(function(x + 0j, y + 0j), dtype=np.complex128)
                value = np.real(complex_value)
                # A formula that leaves the reals (sqrt or log of a negative, a fractional power of
                # a negative) has no real value there: NaN, never the real part of a complex number.
                not_real = ~(np.abs(np.imag(complex_value)) <= 1e-12 * np.maximum(1.0, np.abs(value)))
                along_x = np.imag(np.asarray(function(x + step, y + 0j), dtype=np.complex128)) / _COMPLEX_STEP
                along_y = np.imag(np.asarray(function(x + 0j, y + step), dtype=np.complex128)) / _COMPLEX_STEP
                arrays = [np.array(np.broadcast_to(a, x.shape), dtype=np.float64) for a in (value, along_x, along_y)]
                mask = np.broadcast_to(not_real, x.shape)
                for array in arrays:
                    array[mask] = np.nan
                results[name] = arrays
        u, dudx, dudy = results["u"]
        v, dvdx, dvdy = results["v"]
        return FieldValues(u=u, v=v, dudx=dudx, dudy=dudy, dvdx=dvdx, dvdy=dvdy)

    def __repr__(self) -> str:
        return f"ExpressionField({self.params})"


# --------------------------------------------------------------------------------------
# The cantilever


class CantileverField:
    """The end-loaded cantilever of Timoshenko & Goodier, mapped onto the image.

    In beam coordinates (mm; x along the beam from the loaded end x = 0 to the fixed
    end x = L, y up from the neutral axis) the DISTRESS paper's displacements are

    ``u_b = P y / (6 I) [ (3 (L^2 - x^2) - nu y^2) / E + (y^2 - 3 c^2) / G ]``,
    ``v_b = P / (6 E I) [ x (3 nu y^2 + x^2) + L^2 (2 L - 3 x) ]``.

    Beam and image are related by ``x_b = x_left + x_direction (x + 0.5) / px_per_mm``
    and ``y_b = -(y - axis_row) / px_per_mm`` (beam y up = image y down), and the
    image displacement is ``u = M k s u_b``, ``v = -M k v_b`` with the scale
    ``k = px_per_mm``, the axis sign ``s = x_direction`` and the magnification ``M``.
    By the chain rule ``dudx = M du_b/dx_b``, ``dudy = -M s du_b/dy_b``,
    ``dvdx = -M s dv_b/dx_b`` and ``dvdy = M dv_b/dy_b``.

    The gradients returned are the exact derivatives of the ``u, v`` that move the
    speckles: ``du_b/dx_b = -P x y / (E I)``, ``dv_b/dy_b = nu P x y / (E I)``,
    ``du_b/dy_b + dv_b/dx_b = -P (c^2 - y^2) / (2 I G)``. The paper's strain
    formulas ``exx = -3 P x y / (2 c^3 E)`` etc. are these with ``I = 2 c^3 / 3``
    (a section of unit thickness); with the paper's ``I = 175 mm^4`` they differ from
    the derivatives by the factor ``3 I / (2 c^3)`` (see :meth:`paper_strain`).
    """

    name = "cantilever"

    def __init__(self, *, P: float, E: float, I: float, nu: float, G: float, c: float, L: float,
                 x_left: float, x_direction: float, px_per_mm: float, axis_row: float,
                 magnification: float, max_displacement: float) -> None:
        self.params = {"P": float(P), "E": float(E), "I": float(I), "nu": float(nu), "G": float(G),
                       "c": float(c), "L": float(L), "x_left": float(x_left),
                       "x_direction": float(x_direction), "px_per_mm": float(px_per_mm),
                       "axis_row": float(axis_row), "max_displacement": float(max_displacement),
                       "magnification": float(magnification)}

    # beam-coordinate helpers -----------------------------------------------------------
    def to_beam(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Beam coordinates (mm) of image points ``(x, y)`` (px)."""
        p = self.params
        x, y = _as_arrays(x, y)
        x_beam = p["x_left"] + p["x_direction"] * (x + 0.5) / p["px_per_mm"]
        y_beam = -(y - p["axis_row"]) / p["px_per_mm"]
        return x_beam, y_beam

    def beam_displacement(self, x_beam, y_beam) -> dict[str, np.ndarray]:
        """The paper's ``u_b, v_b`` (mm, unmagnified) and their exact derivatives."""
        p = self.params
        P, E, I, nu, G, c, L = (p[k] for k in ("P", "E", "I", "nu", "G", "c", "L"))
        xb, yb = _as_arrays(x_beam, y_beam)
        u_b = P * yb / (6.0 * I) * ((3.0 * (L**2 - xb**2) - nu * yb**2) / E + (yb**2 - 3.0 * c**2) / G)
        v_b = P / (6.0 * E * I) * (xb * (3.0 * nu * yb**2 + xb**2) + L**2 * (2.0 * L - 3.0 * xb))
        du_dx = -P * xb * yb / (E * I)
        du_dy = P / (6.0 * I) * ((3.0 * (L**2 - xb**2) - 3.0 * nu * yb**2) / E + (3.0 * yb**2 - 3.0 * c**2) / G)
        dv_dx = P / (6.0 * E * I) * (3.0 * nu * yb**2 + 3.0 * xb**2 - 3.0 * L**2)
        dv_dy = nu * P * xb * yb / (E * I)
        return {"u": u_b, "v": v_b, "dudx": du_dx, "dudy": du_dy, "dvdx": dv_dx, "dvdy": dv_dy}

    def evaluate(self, x, y) -> FieldValues:
        """Displacement (px) and exact gradients at reference points ``(x, y)`` (px)."""
        p = self.params
        scale, sign, mag = p["px_per_mm"], p["x_direction"], p["magnification"]
        beam = self.beam_displacement(*self.to_beam(x, y))
        return FieldValues(u=mag * scale * sign * beam["u"], v=-mag * scale * beam["v"],
                           dudx=mag * beam["dudx"], dudy=-mag * sign * beam["dudy"],
                           dvdx=-mag * sign * beam["dvdx"], dvdy=mag * beam["dvdy"])

    def displacement(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Only ``(u, v)`` in px at reference points (the same values as :meth:`evaluate`)."""
        p = self.params
        P, E, I, nu, G, c, L = (p[k] for k in ("P", "E", "I", "nu", "G", "c", "L"))
        xb, yb = self.to_beam(x, y)
        u_b = P * yb / (6.0 * I) * ((3.0 * (L**2 - xb**2) - nu * yb**2) / E + (yb**2 - 3.0 * c**2) / G)
        v_b = P / (6.0 * E * I) * (xb * (3.0 * nu * yb**2 + xb**2) + L**2 * (2.0 * L - 3.0 * xb))
        scale, mag = p["px_per_mm"], p["magnification"]
        return mag * scale * p["x_direction"] * u_b, -mag * scale * v_b

    def paper_strain(self, x, y) -> dict[str, np.ndarray]:
        """The paper's strain formulas, in image axes and magnified like the field.

        ``exx = -3 P x y / (2 c^3 E)``, ``eyy = 3 nu P x y / (2 c^3 E)``,
        ``gxy = -3 P / (4 c G) (1 - y^2 / c^2)`` in beam coordinates, times ``M``, with
        the shear's sign turned by the axis flips like ``dudy + dvdx``. They equal the
        field's gradients times :meth:`paper_strain_ratio` ``= 2 c^3 / (3 I)``.
        """
        p = self.params
        P, E, nu, G, c = (p[k] for k in ("P", "E", "nu", "G", "c"))
        xb, yb = self.to_beam(x, y)
        mag, sign = p["magnification"], p["x_direction"]
        return {"exx": mag * (-3.0 * P * xb * yb / (2.0 * c**3 * E)),
                "eyy": mag * (3.0 * nu * P * xb * yb / (2.0 * c**3 * E)),
                "gxy": -mag * sign * (-3.0 * P / (4.0 * c * G) * (1.0 - yb**2 / c**2))}

    def paper_strain_ratio(self) -> float:
        """``paper formula / exact derivative`` for every strain component: ``3 I / (2 c^3)``."""
        return 3.0 * self.params["I"] / (2.0 * self.params["c"] ** 3)

    def __repr__(self) -> str:
        return f"CantileverField({self.params})"


def _largest_displacement(model: CantileverField, width: int, height: int) -> float:
    """Largest ``sqrt(u^2 + v^2)`` over all reference pixel centres, worked in row chunks."""
    columns = np.arange(width, dtype=np.float64)
    largest = 0.0
    rows_per_chunk = max(1, 2_000_000 // max(width, 1))
    for start in range(0, height, rows_per_chunk):
        rows = np.arange(start, min(height, start + rows_per_chunk), dtype=np.float64)
        u, v = model.displacement(columns[None, :], rows[:, None])
        largest = max(largest, float(np.max(np.hypot(u, v))))
    return largest


# --------------------------------------------------------------------------------------
# The factory


def _make_cantilever(p: Mapping[str, Any], width: int, height: int) -> CantileverField:
    name = "cantilever"
    P = _number(name, "P", p, 4.8)
    E = _number(name, "E", p, 69_000.0)
    I = _number(name, "I", p, 175.0)
    nu = _number(name, "nu", p, 0.334)
    G = _number(name, "G", p, 26_000.0)
    c = _number(name, "c", p, 25.0)
    L = _number(name, "L", p, 110.0)
    for key, value in (("E", E), ("I", I), ("G", G), ("c", c), ("L", L)):
        if value <= 0:
            msg = f"Field 'cantilever' key {key!r} must be positive, not {value:g}."
            raise ParameterError(msg)
    x_direction = _number(name, "x_direction", p, 1.0)
    if x_direction not in (1.0, -1.0):
        msg = f"Field 'cantilever' key 'x_direction' must be 1 or -1, not {x_direction:g}."
        raise ParameterError(msg)
    x_left = _number(name, "x_left", p, 0.0 if x_direction > 0 else L)
    px_per_mm = _number(name, "px_per_mm", p, width / L)
    if px_per_mm <= 0:
        msg = f"Field 'cantilever' key 'px_per_mm' must be positive, not {px_per_mm:g}."
        raise ParameterError(msg)
    axis_row = _number(name, "axis_row", p, (height - 1) / 2.0)
    given_magnification = p.get("magnification") is not None and p.get("magnification") != "auto"
    unit = CantileverField(P=P, E=E, I=I, nu=nu, G=G, c=c, L=L, x_left=x_left, x_direction=x_direction,
                           px_per_mm=px_per_mm, axis_row=axis_row, magnification=1.0, max_displacement=0.0)
    largest_unit = _largest_displacement(unit, width, height)
    if given_magnification:
        magnification = _number(name, "magnification", p, 1.0)
        max_displacement = magnification * largest_unit
        if p.get("max_displacement") is not None:
            asked = _number(name, "max_displacement", p, 0.0)
            if not math.isclose(asked, max_displacement, rel_tol=1e-9, abs_tol=1e-12):
                msg = (f"Field 'cantilever': give max_displacement ({asked:g} px) or magnification "
                       f"({magnification:g}, which gives {max_displacement:.6g} px), not both.")
                raise ParameterError(msg)
            max_displacement = asked
    else:
        max_displacement = _number(name, "max_displacement", p, 0.01 * width)
        if max_displacement < 0:
            msg = f"Field 'cantilever' key 'max_displacement' must be >= 0 px, not {max_displacement:g}."
            raise ParameterError(msg)
        if largest_unit == 0.0:
            msg = "Field 'cantilever' has no displacement over the image (P = 0?); set P to a non-zero load."
            raise ParameterError(msg)
        magnification = max_displacement / largest_unit
    return CantileverField(P=P, E=E, I=I, nu=nu, G=G, c=c, L=L, x_left=x_left, x_direction=x_direction,
                           px_per_mm=px_per_mm, axis_row=axis_row, magnification=magnification,
                           max_displacement=max_displacement)


def make_field(name: str, params: Mapping[str, float | str] | None = None, *, width: int, height: int):
    """Build a displacement model from its name and options, resolving defaults.

    Parameters
    ----------
    name : str
        One of ``translation, affine, rotation, sinusoid, expression, cantilever``.
    params : mapping of str to float or str, optional
        The field's keys (see :data:`FIELD_KEYS`); numbers may be given as strings.
        Missing keys take their defaults, some of which depend on the image size.
    width, height : int
        Image size in pixels.

    Returns
    -------
    model
        An object with ``name``, ``params`` (fully resolved, JSON-serialisable) and
        ``evaluate(x, y) -> FieldValues``. ``make_field(model.name, model.params,
        width=width, height=height)`` rebuilds the same model.

    Raises
    ------
    ParameterError
        For an unknown field or key, a value of the wrong type or out of range.

    Examples
    --------
    >>> model = make_field("translation", {"u": "0.25"}, width=100, height=80)
    >>> model.params
    {'u': 0.25, 'v': 0.0}
    >>> float(model.evaluate(3.0, 4.0).u)
    0.25
    """
    params = dict(params or {})
    if name not in FIELD_KEYS:
        raise _unknown_field(name)
    _check_keys(name, params)
    if int(width) < 1 or int(height) < 1:
        msg = f"Image size must be positive, not {width} x {height} px."
        raise ParameterError(msg)
    width, height = int(width), int(height)
    centre_x, centre_y = (width - 1) / 2.0, (height - 1) / 2.0
    if name == "translation":
        return TranslationField(u=_number(name, "u", params, 0.0), v=_number(name, "v", params, 0.0))
    if name == "affine":
        return AffineField(exx=_number(name, "exx", params, 0.0), eyy=_number(name, "eyy", params, 0.0),
                           gxy=_number(name, "gxy", params, 0.0),
                           rotation=_number(name, "rotation", params, 0.0),
                           x0=_number(name, "x0", params, centre_x), y0=_number(name, "y0", params, centre_y))
    if name == "rotation":
        return RotationField(angle=_number(name, "angle", params, 1.0), x0=_number(name, "x0", params, centre_x),
                             y0=_number(name, "y0", params, centre_y))
    if name == "sinusoid":
        period = _number(name, "period", params, width / 5.0)
        if period <= 0:
            msg = f"Field 'sinusoid' key 'period' must be positive, not {period:g} px."
            raise ParameterError(msg)
        component = str(params.get("component", "v")).strip()
        if component not in ("u", "v"):
            msg = f"Field 'sinusoid' key 'component' must be u or v, not {component!r}."
            raise ParameterError(msg)
        return SinusoidField(amplitude=_number(name, "amplitude", params, 0.5), period=period,
                             angle=_number(name, "angle", params, 0.0), component=component,
                             phase=_number(name, "phase", params, 0.0))
    if name == "expression":
        model = ExpressionField(u=str(params.get("u", "0")), v=str(params.get("v", "0")))
        # Check the formulas over the image (a coarse grid and the corners): finite everywhere.
        xs = np.linspace(0.0, width - 1.0, min(width, 64))
        ys = np.linspace(0.0, height - 1.0, min(height, 64))
        values = model.evaluate(xs[None, :], ys[:, None])
        for key, array in (("u", values.u), ("v", values.v), ("u", values.dudx), ("u", values.dudy),
                           ("v", values.dvdx), ("v", values.dvdy)):
            if not np.all(np.isfinite(array)):
                msg = (f"Field 'expression' key {key!r}: {model.params[key]!r} is not finite (or not "
                       f"differentiable) everywhere on the image.")
                raise ParameterError(msg)
        return model
    return _make_cantilever(params, width, height)
