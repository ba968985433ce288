"""--prefilter-sigma auto: the prefilter where the reference is aliased, recorded in meta."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.autochoice import choose_prefilter, resolve_prefilter
from dicpipe.errors import ParameterError
from dicpipe.simulate import simulate_from_options, simulate_pair
from tests._cli import invoke, one_sentence


def _e2e(pair, field):
    truth = pair.field.evaluate(field.x[field.valid], field.y[field.valid])
    return float(np.mean(np.hypot(field.u[field.valid] - truth.u, field.v[field.valid] - truth.v)))


def test_auto_prefilters_the_papers_images_as_the_recipe_does():
    # measured (paper-500, subset 41, step 20): 0.0031 px with auto and with 1 px, 0.0052 without
    pair = simulate_pair(preset="paper-500", seed=1)
    ref, defo = pair.reference.astype(np.float32), pair.deformed.astype(np.float32)
    auto = correlate_pair(ref, defo, CorrelateOptions(subset_size=41, step=20, prefilter_sigma="auto"))
    given = correlate_pair(ref, defo, CorrelateOptions(subset_size=41, step=20, prefilter_sigma=1.0))
    none = correlate_pair(ref, defo, CorrelateOptions(subset_size=41, step=20, prefilter_sigma=0.0))
    assert auto.meta["prefilter"]["sigma"] == 1.0 and auto.meta["prefilter"]["aliased"] is True
    assert auto.meta["options"]["prefilter_sigma"] == "auto"
    np.testing.assert_array_equal(auto.u, given.u)
    assert _e2e(pair, auto) < 0.7 * _e2e(pair, none)


def test_auto_leaves_a_blurred_image_unfiltered():
    pair = simulate_from_options(width=300, speckle_size=0.03, speckle_spacing=0.03, blur_sigma=1.0, noise_sigma=2.0,
                         bit_depth=8, field="translation", field_params={"u": 0.3}, seed=4)
    ref, defo = pair.reference.astype(np.float32), pair.deformed.astype(np.float32)
    auto = correlate_pair(ref, defo, CorrelateOptions(step=20, prefilter_sigma="auto"))
    none = correlate_pair(ref, defo, CorrelateOptions(step=20, prefilter_sigma=0.0))
    assert auto.meta["prefilter"]["sigma"] == 0.0 and "no prefilter" in auto.meta["prefilter"]["reason"]
    np.testing.assert_array_equal(auto.u, none.u)
    assert none.meta["prefilter"] == {"setting": 0.0, "sigma": 0.0, "reason": "--prefilter-sigma 0 was given (no prefilter)."}


def test_prefilter_setting_is_checked():
    assert resolve_prefilter(1.5, np.zeros((10, 10)))["sigma"] == 1.5
    with pytest.raises(ParameterError, match="prefilter-sigma"):
        CorrelateOptions(prefilter_sigma="sometimes")
    with pytest.raises(ParameterError, match="prefilter-sigma"):
        CorrelateOptions(prefilter_sigma=-1.0)


def test_cli_refuses_a_prefilter_that_is_neither_a_number_nor_auto(tmp_path):
    for name in ("a.tif", "b.tif"):
        (tmp_path / name).write_bytes(b"")
    res = invoke("correlate", tmp_path / "a.tif", tmp_path / "b.tif", "-o", tmp_path / "r.npz",
                 "--prefilter-sigma", "often")
    one_sentence(res, "--prefilter-sigma must be a number of px or 'auto'")


def test_white_noise_is_not_taken_for_aliasing():
    # measured: uniform white noise 38 % of its energy near Nyquist, flatness 1.05; the paper's
    # discs 2.8 % with flatness 0.14
    rng = np.random.default_rng(5)
    decision = choose_prefilter(rng.random((120, 130)))
    assert decision["nyquist_energy_fraction"] > 0.3 and decision["nyquist_flatness"] > 0.9
    assert decision["sigma"] == 0.0 and "flat spectrum" in decision["reason"]
    paper = choose_prefilter(simulate_pair(preset="paper-500", seed=1).reference.astype(float))
    assert paper["nyquist_flatness"] < 0.3 and paper["sigma"] == 1.0 and "aliased signal" in paper["reason"]


def _three_shape_functions(field_name, params, noise):
    """RMS error vector of affine, quadratic and auto on one simulated pair, and auto's meta and result."""
    pair = simulate_from_options(width=300, speckle_size=0.02, speckle_spacing=0.02, blur_sigma=1.0, noise_sigma=noise,
                         bit_depth=8, field=field_name, field_params=params, speckle_motion="deform", seed=5)
    ref, defo = pair.reference.astype(np.float32), pair.deformed.astype(np.float32)
    fields = {name: correlate_pair(ref, defo, CorrelateOptions(step=10, shape_function=name))
              for name in ("affine", "quadratic", "auto")}
    both = fields["affine"].valid & fields["quadratic"].valid & fields["auto"].valid
    truth = pair.field.evaluate(fields["affine"].x[both], fields["affine"].y[both])
    errors = {name: float(np.sqrt(np.mean((f.u[both] - truth.u) ** 2 + (f.v[both] - truth.v) ** 2)))
              for name, f in fields.items()}
    return errors, fields


def test_shape_function_auto_no_false_alarm_on_a_noisy_translation():
    # measured: 0 of 729 points quadratic (affine 0.0068 px RMS, quadratic 0.0131)
    errors, fields = _three_shape_functions("translation", {"u": 0.3, "v": -0.2}, 3.0)
    info = fields["auto"].meta["shape_function"]
    assert info["n_quadratic"] == 0 and info["n_affine"] == int(fields["auto"].valid.sum())
    np.testing.assert_array_equal(fields["auto"].u, fields["affine"].u)
    assert errors["auto"] < 0.6 * errors["quadratic"]
    assert fields["affine"].meta["shape_function"] is None


@pytest.mark.parametrize("noise", [0.0, 3.0])
def test_shape_function_auto_takes_the_quadratic_on_a_wave(noise):
    # measured: 594 of 729 points (81 %) quadratic; RMS affine 0.050 / 0.051, quadratic 0.0043 /
    # 0.0136, auto 0.0040 / 0.0126 px (noise-free / 3 grey levels)
    errors, fields = _three_shape_functions("sinusoid", {"amplitude": 0.5, "period": 100.0, "component": "u"}, noise)
    auto = fields["auto"]
    share = auto.meta["shape_function"]["n_quadratic"] / auto.valid.sum()
    assert 0.6 < share < 0.95
    assert errors["auto"] < 1.05 * errors["quadratic"] and errors["auto"] < 0.3 * errors["affine"]
    # the choice per point: second derivatives where quadratic, NaN where affine
    assert np.count_nonzero(np.isfinite(auto.extras["d2udx2"])) == auto.meta["shape_function"]["n_quadratic"]


def test_shape_function_auto_refuses_the_curvature_correction():
    with pytest.raises(ParameterError, match="auto, which chooses the quadratic"):
        CorrelateOptions(shape_function="auto", curvature_correction=True)


def test_cli_shape_function_auto_writes_the_choice(tmp_path):
    from dicpipe.io.fieldfiles import load_result
    from dicpipe.io.images import write_tiff

    pair = simulate_from_options(width=200, speckle_size=0.03, speckle_spacing=0.03, blur_sigma=1.0, bit_depth=8,
                         field="sinusoid", field_params={"amplitude": 0.5, "period": 80.0, "component": "u"},
                         speckle_motion="deform", seed=2)
    write_tiff(tmp_path / "ref.tif", pair.reference)
    write_tiff(tmp_path / "def.tif", pair.deformed)
    res = invoke("correlate", tmp_path / "ref.tif", tmp_path / "def.tif", "-o", tmp_path / "r.npz",
                 "--shape-function", "auto", "--step", "10", "--quiet")
    assert res.exit_code == 0, res.output
    field = load_result(tmp_path / "r.npz")
    info = field.meta["shape_function"]
    assert info["setting"] == "auto" and info["n_quadratic"] > 0
    assert np.count_nonzero(np.isfinite(field.extras["d2udx2"])) == info["n_quadratic"]
