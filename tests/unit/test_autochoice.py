"""--prefilter-sigma auto: the prefilter where the reference is aliased, recorded in meta."""

from __future__ import annotations

import cv2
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
    # measured: 0 of 729 points quadratic (affine 0.006825 px RMS, quadratic 0.0131); the model error
    # corrected at 27 points (false alarms of the 2-std test, at most 0.0012 px): auto 0.006833, 1.0012 times
    # the affine; every other point is the affine result bit for bit
    errors, fields = _three_shape_functions("translation", {"u": 0.3, "v": -0.2}, 3.0)
    auto, affine = fields["auto"], fields["affine"]
    info = auto.meta["shape_function"]
    assert info["n_quadratic"] == 0 and info["n_affine"] == int(auto.valid.sum())
    corrected = np.isfinite(auto.extras["model_error_u"])
    assert auto.meta["curvature_correction"]["n_corrected"] == int(corrected.sum()) < 0.08 * auto.valid.sum()
    np.testing.assert_array_equal(np.where(corrected, 0.0, auto.u), np.where(corrected, 0.0, affine.u))
    assert errors["auto"] < 1.003 * errors["affine"]
    assert errors["auto"] < 0.6 * errors["quadratic"]
    assert affine.meta["shape_function"] is None and affine.meta["curvature_correction"] is None


@pytest.mark.parametrize("noise", [0.0, 3.0])
def test_shape_function_auto_takes_the_quadratic_on_a_wave(noise):
    # u = 0.5 sin(2 pi x / 100) on exact Gaussian-blob images (tests/unit/_blobs.py: the simulator's
    # discs carry such a wave with a 1 % larger amplitude, docs/defaults.md). Measured: 594 of 729
    # points (81 %) quadratic; RMS affine 0.0543 / 0.0544, quadratic 0.00264 / 0.00939, auto 0.00233
    # / 0.00891 px (noise-free / 3 grey levels): auto also corrects the quadratic points' model error
    from tests.unit._blobs import pair

    def wave(x, y):
        return 0.5 * np.sin(2 * np.pi * x / 100.0), np.zeros_like(y)

    reference, deformed = pair((300, 300), wave, sigma=1.6, seed=5)
    rng = np.random.default_rng(0)
    reference, deformed = ((200 * image + noise * rng.standard_normal(image.shape)).astype(np.float32)
                           for image in (reference, deformed))
    fields = {name: correlate_pair(reference, deformed, CorrelateOptions(step=10, shape_function=name))
              for name in ("affine", "quadratic", "auto")}
    both = fields["affine"].valid & fields["quadratic"].valid & fields["auto"].valid
    true_u, true_v = wave(fields["affine"].x[both], fields["affine"].y[both])
    errors = {name: float(np.sqrt(np.mean((f.u[both] - true_u) ** 2 + (f.v[both] - true_v) ** 2)))
              for name, f in fields.items()}
    auto = fields["auto"]
    share = auto.meta["shape_function"]["n_quadratic"] / auto.valid.sum()
    assert 0.6 < share < 0.95
    assert errors["auto"] < errors["quadratic"] and errors["auto"] < 0.3 * errors["affine"]
    if noise == 0.0:  # the figure for the wave with default options: 0.005 px
        assert errors["auto"] < 0.92 * errors["quadratic"] and errors["auto"] < 0.005
    # the choice per point: second derivatives where quadratic, NaN where affine
    assert np.count_nonzero(np.isfinite(auto.extras["d2udx2"])) == auto.meta["shape_function"]["n_quadratic"]


def test_the_curvature_correction_takes_the_affine_subset_everywhere():
    # the default "auto" with --curvature-correction: the affine subset at every point, corrected
    pair = simulate_from_options(width=200, speckle_size=0.03, speckle_spacing=0.03, blur_sigma=1.0, bit_depth=8,
                                 field="sinusoid", field_params={"amplitude": 0.5, "period": 80.0, "component": "u"},
                                 speckle_motion="deform", seed=2)
    ref, defo = pair.reference.astype(np.float32), pair.deformed.astype(np.float32)
    auto = correlate_pair(ref, defo, CorrelateOptions(step=10, curvature_correction=True))
    affine = correlate_pair(ref, defo, CorrelateOptions(step=10, curvature_correction=True, shape_function="affine"))
    np.testing.assert_array_equal(auto.u, affine.u)
    assert "d2udx2" not in auto.extras and auto.meta["curvature_correction"]["n_corrected"] > 0
    info = auto.meta["shape_function"]
    assert info["n_quadratic"] == 0 and "affine everywhere" in info["reason"]
    with pytest.raises(ParameterError, match="quadratic, which has no such model error"):
        CorrelateOptions(shape_function="quadratic", curvature_correction=True)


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


def test_the_curvature_test_allows_for_its_own_noise_at_the_grids_border():
    # Gradients with the noise of affine subsets and no curvature (the model of
    # dicpipe.correlate.curvature_noise, checked against a Monte Carlo in test_curvature_noise.py).
    # measured over 30 realisations of 53 x 53 points: without the margin 10.5 % of the first and last
    # columns' points chose the quadratic (the one-sided fit is 4 times noisier there), inside 0; with
    # it 1 point in all (a corner, where the fit is noisier still)
    from dicpipe.correlate.autochoice import curvature_test
    from dicpipe.score.noise import predicted_displacement_std
    from tests.unit.test_curvature_noise import _model_gradient_errors

    subset, step, sigma, rng = 31, 5, 2.0, np.random.default_rng(3)
    reference = cv2.GaussianBlur(rng.random((300, 300)), (0, 0), 1.5) * 4000.0
    y, x = np.mgrid[20:281:step, 20:281:step].astype(float)
    valid = np.ones(x.shape, bool)
    std_u, _ = predicted_displacement_std(reference, x, y, subset_size=subset, noise_sigma=sigma)
    rows, cols = y.astype(int), x.astype(int)
    counts = {0.0: np.zeros(x.shape), 2.0: np.zeros(x.shape)}
    for _ in range(30):
        dudx, dudy = _model_gradient_errors(rng.standard_normal((300, 300)), subset)
        dvdx, dvdy = _model_gradient_errors(rng.standard_normal((300, 300)), subset)
        scale = std_u * subset  # the model's errors are in units of sigma_u = sigma_noise / S
        gradients = {name: field[rows, cols] * scale
                     for name, field in (("dudx", dudx), ("dudy", dudy), ("dvdx", dvdx), ("dvdy", dvdy))}
        for confidence in counts:
            test = curvature_test(x, y, valid, gradients, reference, subset_size=subset, noise_sigma=sigma,
                                  confidence=confidence)
            counts[confidence] += test["quadratic"]
    edges = np.zeros(x.shape, bool)
    edges[:, [0, -1]] = True
    inside = np.zeros(x.shape, bool)
    inside[8:-8, 8:-8] = True
    assert counts[0.0][edges].mean() / 30 > 0.05 and counts[0.0][inside].sum() == 0
    assert counts[2.0][inside].sum() == 0 and counts[2.0].sum() <= 3


def _occluded_translation(noise):
    pair = simulate_from_options(width=300, speckle_size=0.02, speckle_spacing=0.02, blur_sigma=1.0, noise_sigma=noise,
                                 bit_depth=8, field="translation", field_params={"u": 0.3, "v": -0.2},
                                 speckle_motion="deform", seed=5)
    ref, defo = pair.reference.astype(np.float32), pair.deformed.astype(np.float32)
    ref[:, :60] = defo[:, :60] = 10.0  # a dark object in front of the specimen's left side, static
    return ref, defo


@pytest.mark.parametrize("noise", [0.0, 3.0])
def test_subsets_across_an_edge_keep_the_affine_subset(noise, monkeypatch):
    # measured RMS error (px), affine / auto / auto without the texture and misfit tests: within a
    # subset of the object's edge, noise 0: 0.4173 / 0.4173 / 0.6333; noise 3: 0.4208 / 0.4208 / 0.6385
    # (these points do not measure the specimen; auto must not make them worse); elsewhere, noise 0:
    # 0.000757 / 0.000757 / 0.000826 (the edge's wrong gradients had entered the neighbours' fits). The
    # model error correction takes no point within 70 px of the edge; elsewhere, with noise 3, it corrects
    # 65 false alarms of its 2-std test (auto 1.0021 times the affine there), none noise-free
    import dicpipe.correlate.autochoice as autochoice

    ref, defo = _occluded_translation(noise)
    affine = correlate_pair(ref, defo, CorrelateOptions(step=5, shape_function="affine"))
    auto = correlate_pair(ref, defo, CorrelateOptions(step=5))
    monkeypatch.setattr(autochoice, "MAX_TEXTURELESS_FRACTION", 1.0)
    monkeypatch.setattr(autochoice, "RESIDUAL_FLOOR_FACTOR", np.inf)
    unguarded = correlate_pair(ref, defo, CorrelateOptions(step=5))
    both = affine.valid & auto.valid & unguarded.valid
    near = both & (affine.x < 60 + 16)

    def rms(field, zone):
        return float(np.sqrt(np.mean((field.u[zone] - 0.3) ** 2 + (field.v[zone] + 0.2) ** 2)))

    assert rms(auto, near) <= rms(affine, near) * 1.001
    assert rms(auto, both & ~near) <= rms(affine, both & ~near) * (1.001 if noise == 0 else 1.004)
    assert not np.any(np.isfinite(auto.extras["model_error_u"]) & (auto.x < 60 + 16 + 31))
    assert rms(unguarded, near) > 1.3 * rms(affine, near)
    assert auto.meta["shape_function"]["n_quadratic"] < 0.5 * unguarded.meta["shape_function"]["n_quadratic"]


def test_with_a_prefilter_the_curvature_test_takes_the_noise_from_before_the_filter(monkeypatch):
    # measured (300 px, noise 3, step 10, --prefilter-sigma 1): no quadratic point, the affine result but
    # at 18 points whose model error the correction subtracts (RMS 1.0006 times the affine's); with the
    # prefiltered images' own noise estimate (0.49 against 3.31 before the filter) 44 points took the
    # quadratic and the RMS error rose from 0.00698 to 0.00765 px
    import dicpipe.correlate.autochoice as autochoice

    pair = simulate_from_options(width=300, speckle_size=0.02, speckle_spacing=0.02, blur_sigma=1.0, noise_sigma=3.0,
                                 bit_depth=8, field="translation", field_params={"u": 0.3, "v": -0.2},
                                 speckle_motion="deform", seed=5)
    ref, defo = pair.reference.astype(np.float32), pair.deformed.astype(np.float32)
    options = CorrelateOptions(step=10, prefilter_sigma=1.0)
    affine = correlate_pair(ref, defo, CorrelateOptions(step=10, prefilter_sigma=1.0, shape_function="affine"))
    auto = correlate_pair(ref, defo, options)
    assert auto.meta["shape_function"]["n_quadratic"] == 0
    corrected = np.isfinite(auto.extras["model_error_u"])
    assert corrected.sum() < 0.05 * auto.valid.sum()
    np.testing.assert_array_equal(np.where(corrected, 0.0, auto.u), np.where(corrected, 0.0, affine.u))
    assert auto.meta["prefilter"]["image_noise_sigma"] == pytest.approx(3.31, abs=0.05)
    original = autochoice.refine_curved_points

    def filtered_noise(*args, **kwargs):
        return original(*args, **{**kwargs, "noise_sigma": None, "prefilter_sigma": 0.0})

    monkeypatch.setattr(autochoice, "refine_curved_points", filtered_noise)
    before = correlate_pair(ref, defo, options)
    assert before.meta["shape_function"]["n_quadratic"] > 10


def test_shape_function_auto_corrects_a_gentle_curvature_that_the_quadratic_would_not_pay_for():
    # A parabolic field (u_xx = 3e-5, v_yy = -2e-5 /px: the affine subset of 41 px reports about 0.004 px
    # too much) on band-limited blobs with noise of 5 % of the pattern's std. Measured (step 8, 729 points):
    # affine 0.00750 px RMS, quadratic everywhere 0.01067, auto 0.00650: no quadratic point, the model
    # error subtracted at 421 points.
    from tests.unit._blobs import pair

    def forward(x, y):
        return 3e-5 * (x - 130.0) ** 2 + 0.3, -2e-5 * (y - 130.0) ** 2 - 0.2

    reference, deformed = pair((260, 260), forward, sigma=1.6, seed=4)
    rng = np.random.default_rng(9)
    noise = 0.05 * reference.std()
    reference = (reference + noise * rng.standard_normal(reference.shape)).astype(np.float32)
    deformed = (deformed + noise * rng.standard_normal(deformed.shape)).astype(np.float32)
    errors, fields = {}, {}
    for shape in ("affine", "auto", "quadratic"):
        fields[shape] = correlate_pair(reference, deformed, CorrelateOptions(subset_size=41, step=8, shape_function=shape))
        u, v = forward(fields[shape].x, fields[shape].y)
        ok = fields[shape].valid
        errors[shape] = float(np.sqrt(np.mean((fields[shape].u - u)[ok] ** 2 + (fields[shape].v - v)[ok] ** 2)))
    auto = fields["auto"]
    info = auto.meta["curvature_correction"]
    corrected = np.isfinite(auto.extras["model_error_u"])
    assert auto.meta["shape_function"]["n_quadratic"] == 0
    assert info["setting"] == "auto" and info["n_corrected"] == int(corrected.sum()) > 0.4 * auto.valid.sum()
    assert info["window_px"] == 123 and "model error subtracted" in info["reason"]
    np.testing.assert_allclose(auto.u[corrected], fields["affine"].u[corrected] - auto.extras["model_error_u"][corrected],
                               rtol=0, atol=1e-12)
    assert errors["auto"] < 0.9 * errors["affine"] and errors["auto"] < 0.7 * errors["quadratic"]


def test_the_model_error_is_corrected_only_where_significant_and_its_noise_is_low():
    # A parabolic field's gradients (u_xx = k) on a 29 x 29 grid at step 5, subset 31: the texture-free
    # model error is k (31^2 - 1) / 24 = 4e-3 px. With a negligible random error every point whose
    # estimate's std is at most MAX_CORRECTION_NOISE of it is corrected (the grid's interior; the border's
    # one-sided fits are noisier), none where the random error makes the error insignificant, and never a
    # point already measured with the quadratic subset. Measured: 420 of 841 points corrected, median
    # 0.00390 px.
    from dicpipe.correlate.autochoice import MAX_CORRECTION_NOISE, correct_significant_model_error
    from dicpipe.correlate.curvature import affine_model_error
    from dicpipe.correlate.curvature_noise import model_error_noise_factor
    from tests.unit._blobs import pair

    reference, _ = pair((200, 200), lambda x, y: (0.0 * x, 0.0 * y), sigma=1.6, seed=3)
    y, x = np.mgrid[30:171:5, 30:171:5].astype(np.float64)
    k = 1e-4
    params = np.full(x.shape + (12,), np.nan)
    params[:, :, :6] = 0.0
    params[:, :, 2] = k * (x - 100.0)  # dudx
    params[5, 5, 6:] = 0.0  # one point measured with the quadratic subset
    usable = np.ones(x.shape, bool)
    zncc = np.ones(x.shape)
    expected = k * (31 ** 2 - 1) / 24.0
    tiny = correct_significant_model_error(None, reference, x, y, params, zncc, usable, np.full(x.shape, 1e-6),
                                           subset_size=31, floor=1.0)
    corrected = np.isfinite(tiny["error_u"])
    estimate = affine_model_error(x, y, usable, {"dudx": params[:, :, 2], "dudy": 0 * x, "dvdx": 0 * x, "dvdy": 0 * x},
                                  subset_size=31, window=93)
    factor = model_error_noise_factor(estimate.usable, estimate.fit_models, estimate.window_points, steps=(5.0, 5.0),
                                      subset_size=31)
    quiet = factor <= MAX_CORRECTION_NOISE
    quiet[5, 5] = False
    np.testing.assert_array_equal(corrected, quiet)
    assert corrected[14, 14] and not corrected[0, 0] and not corrected[5, 5]  # centre; corner; quadratic
    assert 0.3 * corrected.size < corrected.sum() < 0.9 * corrected.size
    assert tiny["info"]["n_corrected"] == int(corrected.sum()) and tiny["info"]["setting"] == "auto"
    # each subset's own weighting spreads the error around the texture-free value
    assert np.median(tiny["error_u"][corrected]) == pytest.approx(expected, rel=0.15)
    assert np.all(np.isfinite(tiny["error_v"][corrected]))
    huge = correct_significant_model_error(None, reference, x, y, params, zncc, usable, np.full(x.shape, 1.0),
                                           subset_size=31, floor=1.0)
    assert huge["info"]["n_corrected"] == 0 and np.all(np.isnan(huge["error_u"]))
