"""The analytic displacement models: exact gradients, round trips, the cantilever's formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dicpipe.errors import ParameterError
from dicpipe.simulate.fields import FIELD_KEYS, CantileverField, FieldValues, make_field

WIDTH, HEIGHT = 200, 150

EXAMPLES = [
    ("translation", {"u": 0.37, "v": -0.21}),
    ("affine", {"exx": 1e-3, "eyy": -2e-3, "gxy": 5e-4, "rotation": 2.0}),
    ("rotation", {"angle": 3.0, "x0": 10.0}),
    ("sinusoid", {"amplitude": 0.8, "period": 40.0, "angle": 30.0, "component": "u"}),
    ("sinusoid", {"amplitude": 0.8, "period": 33.0, "angle": -60.0, "component": "v", "phase": 15}),
    ("expression", {"u": "0.5*sin(2*pi*x/100) + 1e-4*x*y", "v": "1e-3*y - exp(-(x-50)**2/400)"}),
    ("cantilever", {}),
    ("cantilever", {"x_direction": -1, "max_displacement": 3.0, "axis_row": 40}),
]


def _points():
    rng = np.random.default_rng(7)
    return rng.uniform(0, WIDTH - 1, 50), rng.uniform(0, HEIGHT - 1, 50)


@pytest.mark.parametrize(("name", "params"), EXAMPLES)
def test_gradients_are_derivatives_of_the_displacement(name, params):
    model = make_field(name, params, width=WIDTH, height=HEIGHT)
    x, y = _points()
    values = model.evaluate(x, y)
    step = 1e-4
    plus_x, minus_x = model.evaluate(x + step, y), model.evaluate(x - step, y)
    plus_y, minus_y = model.evaluate(x, y + step), model.evaluate(x, y - step)
    # Central differences with h = 1e-4 px: truncation ~h^2 f''' and rounding ~1e-16*|u|/h;
    # the largest difference measured over these examples is 3e-10; the bound is 1e-8.
    for grad, plus, minus, comp in (("dudx", plus_x, minus_x, "u"), ("dudy", plus_y, minus_y, "u"),
                                    ("dvdx", plus_x, minus_x, "v"), ("dvdy", plus_y, minus_y, "v")):
        numeric = (getattr(plus, comp) - getattr(minus, comp)) / (2 * step)
        np.testing.assert_allclose(getattr(values, grad), numeric, rtol=0, atol=1e-8, err_msg=grad)
    assert values.u.dtype == np.float64 and values.u.shape == x.shape
    np.testing.assert_array_equal(values.gxy(), values.dudy + values.dvdx)
    np.testing.assert_array_equal(values.exx(), values.dudx)
    np.testing.assert_array_equal(values.eyy(), values.dvdy)


@pytest.mark.parametrize(("name", "params"), EXAMPLES)
def test_make_field_round_trip_rebuilds_the_same_model(name, params):
    model = make_field(name, params, width=WIDTH, height=HEIGHT)
    again = make_field(model.name, model.params, width=WIDTH, height=HEIGHT)
    assert again.params == model.params
    assert set(model.params) == set(FIELD_KEYS[name])
    x, y = _points()
    first, second = model.evaluate(x, y), again.evaluate(x, y)
    for key in ("u", "v", "dudx", "dudy", "dvdx", "dvdy"):
        np.testing.assert_array_equal(getattr(first, key), getattr(second, key))
    import json

    json.dumps(model.params)  # JSON-serialisable


def test_values_broadcast_to_grid_shape():
    model = make_field("translation", {"u": 1}, width=10, height=10)
    values = model.evaluate(np.arange(4.0)[None, :], np.arange(3.0)[:, None])
    assert isinstance(values, FieldValues)
    assert values.u.shape == (3, 4) and values.dvdy.shape == (3, 4)


def test_unknown_field_and_key_list_the_valid_ones():
    with pytest.raises(ParameterError, match="choose one of translation, affine"):
        make_field("twist", {}, width=10, height=10)
    with pytest.raises(ParameterError, match="valid keys are u, v"):
        make_field("translation", {"w": 1}, width=10, height=10)
    with pytest.raises(ParameterError, match="must be a number"):
        make_field("translation", {"u": "abc"}, width=10, height=10)
    with pytest.raises(ParameterError, match="component"):
        make_field("sinusoid", {"component": "w"}, width=10, height=10)


@pytest.mark.parametrize("formula", ["__import__('os').system('true')", "x.real", "abs(x)", "[x]",
                                     "sin(x, y)", "z + 1", "x if y else 1", "lambda: 1"])
def test_expression_rejects_anything_outside_the_whitelist(formula):
    with pytest.raises(ParameterError, match="Field 'expression'"):
        make_field("expression", {"u": formula}, width=10, height=10)


@pytest.mark.parametrize("formula", ["log(x - 5)", "sqrt(x - 5)", "(y - 3)**0.5", "log(x - 4.5)", "1/(x-2)"])
def test_expression_that_is_not_real_and_finite_on_the_image_is_rejected(formula):
    with pytest.raises(ParameterError, match="not finite"):
        make_field("expression", {"v": formula}, width=10, height=10)


def test_expression_is_nan_where_it_has_no_real_value():
    model = make_field("expression", {"u": "sqrt(x + 1)"}, width=10, height=10)
    values = model.evaluate(np.array([3.0, -5.0]), np.array([0.0, 0.0]))
    np.testing.assert_allclose(values.u[0], 2.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(values.dudx[0], 0.25, rtol=0, atol=1e-15)
    assert np.isnan(values.u[1]) and np.isnan(values.dudx[1])


def test_expression_complex_step_gradients_are_exact():
    model = make_field("expression", {"u": "0.5*sin(2*pi*x/100)", "v": "1e-3*y + x**3/1e6"},
                       width=100, height=100)
    x, y = _points()
    values = model.evaluate(x, y)
    np.testing.assert_allclose(values.dudx, 0.5 * 2 * np.pi / 100 * np.cos(2 * np.pi * x / 100), rtol=0,
                               atol=1e-16)
    np.testing.assert_allclose(values.dvdx, 3 * x**2 / 1e6, rtol=0, atol=1e-16)
    np.testing.assert_array_equal(values.dvdy, 1e-3)
    np.testing.assert_array_equal(values.dudy, 0.0)


def test_affine_without_rotation_has_the_given_strains_and_rotation_is_rigid():
    model = make_field("affine", {"exx": 2e-3, "eyy": -1e-3, "gxy": 4e-4}, width=WIDTH, height=HEIGHT)
    values = model.evaluate(3.0, 4.0)
    # (1 + exx) - 1 in float64: exact to rounding (measured 1.7e-18).
    np.testing.assert_allclose([float(values.exx()), float(values.eyy()), float(values.gxy())],
                               [2e-3, -1e-3, 4e-4], rtol=0, atol=1e-17)
    assert model.params["x0"] == (WIDTH - 1) / 2 and model.params["y0"] == (HEIGHT - 1) / 2
    rotation = make_field("rotation", {"angle": 30.0}, width=WIDTH, height=HEIGHT)
    x, y = _points()
    values = rotation.evaluate(x, y)
    centre = np.array([(WIDTH - 1) / 2, (HEIGHT - 1) / 2])
    before = np.hypot(x - centre[0], y - centre[1])
    after = np.hypot(x + values.u - centre[0], y + values.v - centre[1])
    np.testing.assert_allclose(after, before, rtol=0, atol=1e-12)
    # +30 degrees turns +x towards +y (down): the point right of the centre moves down.
    right = rotation.evaluate(centre[0] + 10.0, centre[1])
    np.testing.assert_allclose([float(right.u), float(right.v)],
                               [10 * math.cos(math.pi / 6) - 10, 10 * math.sin(math.pi / 6)], rtol=0, atol=1e-12)


def test_cantilever_displacement_follows_the_paper_formula_through_the_mapping():
    model = make_field("cantilever", {}, width=500, height=500)
    p = model.params
    assert p["px_per_mm"] == 500 / 110 and p["axis_row"] == 249.5 and p["x_left"] == 0.0
    # The default magnification makes the largest |(u, v)| over the pixel centres 1 % of the width.
    columns, rows = np.meshgrid(np.arange(500.0), np.arange(500.0))
    values = model.evaluate(columns, rows)
    np.testing.assert_allclose(np.max(np.hypot(values.u, values.v)), 5.0, rtol=0, atol=1e-12)
    # By hand at one pixel: beam x = (x + 0.5)/k, beam y = -(y - 249.5)/k.
    x, y = 120.0, 60.0
    k, M = p["px_per_mm"], p["magnification"]
    xb, yb = (x + 0.5) / k, -(y - 249.5) / k
    P, E, I, nu, G, c, L = 4.8, 69000.0, 175.0, 0.334, 26000.0, 25.0, 110.0
    u_b = P * yb / (6 * I) * ((3 * (L**2 - xb**2) - nu * yb**2) / E + (yb**2 - 3 * c**2) / G)
    v_b = P / (6 * E * I) * (xb * (3 * nu * yb**2 + xb**2) + L**2 * (2 * L - 3 * xb))
    point = model.evaluate(x, y)
    np.testing.assert_allclose([float(point.u), float(point.v)], [M * k * u_b, -M * k * v_b], rtol=0, atol=1e-12)
    u_only, v_only = model.displacement(columns, rows)
    np.testing.assert_array_equal(u_only, values.u)
    np.testing.assert_array_equal(v_only, values.v)
    # The loaded end (left) moves the most; the fixed end (right) does not move on the axis.
    assert abs(float(model.evaluate(-0.5, 249.5).v)) > 3.5  # 3.93 px; corners reach 5 px with u
    np.testing.assert_allclose(float(model.evaluate(499.5, 249.5).v), 0.0, rtol=0, atol=1e-12)


def test_cantilever_gradients_against_the_paper_strain_equations():
    """The paper's strain formulas hold for I = 2c^3/3; with I = 175 mm^4 they are the derivative
    times 3I/(2c^3) (see the NOTE in the simulate docs)."""
    x, y = _points()
    unit_thickness = make_field("cantilever", {"I": 2 * 25.0**3 / 3}, width=WIDTH, height=HEIGHT)
    values, paper = unit_thickness.evaluate(x, y), unit_thickness.paper_strain(x, y)
    np.testing.assert_allclose(unit_thickness.paper_strain_ratio(), 1.0, rtol=0, atol=1e-15)
    # Closed form by hand, image axes: exx = M(-3Pxy/(2c^3E)), eyy = M(3 nu P x y/(2c^3E)),
    # gxy = -M(-3P/(4cG)(1-y^2/c^2)) (the y flip turns the shear's sign).
    p = unit_thickness.params
    xb, yb = unit_thickness.to_beam(x, y)
    M = p["magnification"]
    exx = M * (-3 * 4.8 * xb * yb / (2 * 25.0**3 * 69000.0))
    eyy = M * (3 * 0.334 * 4.8 * xb * yb / (2 * 25.0**3 * 69000.0))
    gxy = -M * (-3 * 4.8 / (4 * 25.0 * 26000.0) * (1 - yb**2 / 25.0**2))
    scale = np.max(np.abs(values.dudx))
    # Agreement to rounding: measured 1e-19 abs on strains ~1e-3; bound 1e-15.
    for got, formula, expected in ((values.exx(), paper["exx"], exx), (values.eyy(), paper["eyy"], eyy),
                                   (values.gxy(), paper["gxy"], gxy)):
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15 * max(scale, 1.0))
        np.testing.assert_allclose(formula, expected, rtol=0, atol=1e-15 * max(scale, 1.0))
    # With the paper's I the formulas and the derivatives differ by exactly 3I/(2c^3).
    paper_beam = make_field("cantilever", {}, width=WIDTH, height=HEIGHT)
    assert isinstance(paper_beam, CantileverField)
    ratio = paper_beam.paper_strain_ratio()
    np.testing.assert_allclose(ratio, 3 * 175.0 / (2 * 25.0**3), rtol=1e-15, atol=0)
    values, paper = paper_beam.evaluate(x, y), paper_beam.paper_strain(x, y)
    for got, formula in ((values.exx(), paper["exx"]), (values.eyy(), paper["eyy"]), (values.gxy(), paper["gxy"])):
        np.testing.assert_allclose(formula, ratio * got, rtol=1e-12, atol=1e-18)


def test_cantilever_magnification_and_max_displacement():
    model = make_field("cantilever", {"magnification": 2.0}, width=WIDTH, height=HEIGHT)
    again = make_field("cantilever", {"max_displacement": model.params["max_displacement"]},
                       width=WIDTH, height=HEIGHT)
    np.testing.assert_allclose(again.params["magnification"], 2.0, rtol=1e-13, atol=0)
    with pytest.raises(ParameterError, match="not both"):
        make_field("cantilever", {"magnification": 2.0, "max_displacement": 1.0}, width=WIDTH, height=HEIGHT)
    with pytest.raises(ParameterError, match="P = 0"):
        make_field("cantilever", {"P": 0.0}, width=WIDTH, height=HEIGHT)
    with pytest.raises(ParameterError, match="x_direction"):
        make_field("cantilever", {"x_direction": 2}, width=WIDTH, height=HEIGHT)
