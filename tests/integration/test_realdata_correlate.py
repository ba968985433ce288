"""correlate_pair on external image sets (../shared/realdata; skipped if absent).

Sets with a known truth (Sample 3, DICe, OpenCorr) are checked against it; two real
experiments (muDIC dog-bone, Challenge Sample 12 with its mask) against the published
orientation values and the mask rules.

Coarse grids (step 25 px, 361 points per pair) keep these fast. Measured errors are in the
comments (this machine, dicpipe defaults: subset 31, search radius 6, the default
interpolation of dicpipe.correlate.interp); the bounds leave a margin. See README, section correlate.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.fields import GRADIENT_NAMES
from dicpipe.io.images import read_image

pytestmark = pytest.mark.realdata


def correlate(reference, deformed, *, step=25, **options):
    return correlate_pair(read_image(reference).data, read_image(deformed).data,
                          CorrelateOptions(step=step, **options))


def test_sample3_subpixel_translations(realdata):
    folder = realdata / "dicchallenge1_sample3_translation"
    reference = folder / "Sample3 Reference.tif"
    for k in range(11):
        (deformed,) = folder.glob(f"Sample3-{k:03d} *.tif")
        truth = 0.1 * k
        field = correlate(reference, deformed, method="extended")
        assert field.valid.sum() == 361
        # Extended DIC: measured |mean error| <= 0.0030 px over the 11 frames (u and v), std 0.0035-0.0041 px
        np.testing.assert_allclose([np.nanmean(field.u), np.nanmean(field.v)], truth, rtol=0, atol=0.005)
        if k in (3, 5, 8):
            basic = correlate(reference, deformed, method="basic")
            # Basic DIC: measured |mean error| <= 0.0077 px over the 11 frames, std 0.013-0.018 px
            np.testing.assert_allclose([np.nanmean(basic.u), np.nanmean(basic.v)], truth, rtol=0, atol=0.015)


def test_dice_integer_shifts_are_exact(realdata):
    folder = realdata / "dice_integer_pixel_shift"
    for k in (1, 2, 5, 10, 15):
        field = correlate(folder / "ref.tif", folder / f"def_{k}.tif", method="extended")
        # 10 and 15 px exceed the search radius (6 px): the seeded propagation takes over
        assert field.meta["initial_guess_strategy"] == ("seeded" if k >= 10 else "search")
        assert field.valid.sum() == 361
        # measured max |error| 1e-5 px at every point
        np.testing.assert_allclose(field.u[field.valid], k, rtol=0, atol=1e-3)
        np.testing.assert_allclose(field.v[field.valid], k, rtol=0, atol=1e-3)
    basic = correlate(folder / "ref.tif", folder / "def_15.tif", method="basic")
    assert basic.valid.sum() == 361
    # Basic DIC on whole-pixel shifts: measured max |error| 0.057 (u), 0.065 (v) px (3 x 3 fit bias)
    np.testing.assert_allclose(basic.u[basic.valid], 15, rtol=0, atol=0.1)
    np.testing.assert_allclose(basic.v[basic.valid], 15, rtol=0, atol=0.1)


@pytest.mark.parametrize("pattern", ["Pattern_1", "Pattern_10"])
def test_opencorr_translation_tension_shear(realdata, pattern):
    folder = realdata / "opencorr_speckle_affine"
    rows = {row["file"]: row for row in csv.DictReader(open(folder / "ground_truth.csv"))}
    for case in ("Translation", "Tension", "Shear"):
        row = {k: float(v) for k, v in rows[f"{pattern}_{case}.bmp"].items() if k not in ("file", "role")}
        field = correlate(folder / f"{pattern}.bmp", folder / f"{pattern}_{case}.bmp", method="extended")
        dx, dy = field.x - row["x_anchor_px"], field.y - row["y_anchor_px"]
        true_u = row["u0_px"] + row["dudx"] * dx + row["dudy"] * dy
        true_v = row["v0_px"] + row["dvdx"] * dx + row["dvdy"] * dy
        error = np.hypot(field.u - true_u, field.v - true_v)[field.valid]
        assert field.valid.sum() == 361
        # measured mean end-to-end error 0.0005-0.0027 px, max 0.0097 px (Pattern_1 tension);
        # the translation's truth itself is 7.085 +/- 0.001 px (SOURCE.md)
        assert error.mean() < 0.005 and error.max() < 0.02
        for name in GRADIENT_NAMES:
            # measured max |gradient error| 0.0012 (dudx, tension)
            np.testing.assert_allclose(field.gradients[name][field.valid], row[name], rtol=0, atol=0.003)
        if case == "Tension":
            basic = correlate(folder / f"{pattern}.bmp", folder / f"{pattern}_{case}.bmp", method="basic")
            basic_error = np.hypot(basic.u - true_u, basic.v - true_v)[basic.valid]
            # Basic DIC: measured mean end-to-end error 0.028 / 0.039 px, 348 / 355 of 361 valid
            assert basic_error.mean() < 0.06 and basic.valid.sum() > 330


def test_mudic_dogbone_large_rigid_motion_and_strain(realdata):
    folder = realdata / "mudic_tensile_dogbone"
    # the gauge section given in SOURCE.md, (316, 209) to (523, 1055) px
    field = correlate(folder / "ut_151.tif", folder / "ut_190.tif", method="extended", roi=(316, 209, 524, 1056))
    # v ~ -52 px is far beyond the search radius: found by the global seed and propagation
    assert field.meta["initial_guess_strategy"] == "seeded"
    assert field.valid.sum() == field.meta["n_measurable"]
    # SOURCE.md (muDIC's own results, for orientation): v about -53 px, eyy about +2.9 %,
    # exx about -1.5 %. Measured here (step 25, 231 points): median v -51.7 px, eyy 0.0295, exx -0.0155.
    assert -56 < np.nanmedian(field.v) < -48
    assert 0.026 < np.nanmedian(field.gradients["dvdy"]) < 0.032
    assert -0.018 < np.nanmedian(field.gradients["dudx"]) < -0.012


def test_sample12_open_hole_with_mask(realdata):
    folder = realdata / "dicchallenge1_sample12_openhole_cfrp"
    mask = read_image(folder / "roi_mask_from_ncorr.png").data
    reference = read_image(folder / "oht_cfrp_00.tiff").data
    deformed = read_image(folder / "oht_cfrp_11.tiff").data
    field = correlate_pair(reference, deformed, CorrelateOptions(step=25), mask=mask)
    measurable = field.meta["n_measurable"]
    # every measurable point inside the mask is measured; the hole and the outside are flagged
    assert measurable > 200 and field.valid.sum() == measurable
    centre_in_mask = mask[field.y.astype(int), field.x.astype(int)] != 0
    assert not np.any(field.valid & ~centre_in_mask)
    assert np.count_nonzero(field.status == 1) > 100  # OUTSIDE_MASK
    # tension along y: measured (step 25; 387 measurable, 213 OUTSIDE_MASK) v from -11.9 to -5.0 px
    # (1-99 %), median eyy 0.0066
    assert 0.004 < np.nanmedian(field.gradients["dvdy"]) < 0.009


def test_opencorr_boolean_tension_45_percent(realdata):
    folder = realdata / "opencorr_boolean_tension_large_strain"
    field = correlate(folder / "utn_00.bmp", folder / "utn_45.bmp", method="extended", step=40)
    # u = 0.45 x (up to 1700 px), v = -0.135 (y - 250): the seeded path; the first seed's
    # whole-image peak (ZNCC 0.79) is rejected and the second one (0.85) accepted
    assert field.meta["initial_guess_strategy"] == "seeded"
    tries = field.meta["seed"]["tries"]
    assert tries[0]["status"] == "LOW_CORRELATION" and tries[-1]["status"] == "OK"
    # every textured point is measured (the flat background is NO_TEXTURE): 744 of 744
    assert field.valid.sum() == field.meta["n_measurable"] == 744
    error = np.hypot(field.u - 0.45 * field.x, field.v + 0.135 * (field.y - 250))[field.valid]
    # measured mean 0.0073 px, max 0.029 px; gradients within 0.0036 of the truth
    assert error.mean() < 0.015 and error.max() < 0.06
    truth = {"dudx": 0.45, "dudy": 0.0, "dvdx": 0.0, "dvdy": -0.135}
    for name, value in truth.items():
        np.testing.assert_allclose(field.gradients[name][field.valid], value, rtol=0, atol=0.008)


def test_openpiv_particle_pair_needs_lower_thresholds_or_the_prefilter(realdata):
    """Particle images (PIV) correlate less than speckle: flagged by default, measured when asked.

    SOURCE.md: about 5 px of flow (u -0.15, v +5.3 px). Measured (step 10, 1632 measurable), the
    images unfiltered (--prefilter-sigma 0): no valid point with the thresholds' defaults (the
    search's integer ZNCC peaks are below 0.8; the seeds' whole-image peaks 0.40-0.56 over 4
    seeding rounds; the warning names the best); with --zncc-threshold 0.4 --seed-zncc-threshold 0.5
    the 93 px seed window has a unique peak (0.46 against 0.08 elsewhere), its IC-GN ZNCC is 0.56,
    the seed-centred search takes over and 1575 points are valid (median u -0.14, v 5.21 px; median
    ZNCC 0.64). With the defaults, --prefilter-sigma auto finds the particle images aliased (12.9 %
    of the energy near Nyquist) and blurs them by 1 px: 122 points then pass ZNCC 0.8 (median 0.84),
    at a median of (-0.0002, 0.0014) px from the unfiltered lower-threshold run at the same points
    (RMS 0.25 px: the particles' own scatter).
    """
    folder = realdata / "openpiv_exp1_pair"
    reference = read_image(folder / "exp1_001_a.bmp").data
    deformed = read_image(folder / "exp1_001_b.bmp").data
    with pytest.warns(UserWarning, match=r"best seed.s whole-image peak reached ZNCC 0\.[3-6]"):
        flagged = correlate_pair(reference, deformed, CorrelateOptions(step=10, prefilter_sigma=0))
    assert not flagged.valid.any() and np.isnan(flagged.u).all()
    field = correlate_pair(reference, deformed,
                           CorrelateOptions(step=10, zncc_threshold=0.4, seed_zncc_threshold=0.5, prefilter_sigma=0))
    assert field.meta["initial_guess_strategy"] == "seeded" and field.meta["seed"]["centred_search"]
    seed = field.meta["seed"]["tries"][0]
    assert seed["status"] == "OK" and seed["zncc"] - seed["second_zncc"] > 0.3
    assert field.valid.sum() > 0.9 * field.meta["n_measurable"]
    np.testing.assert_allclose([np.nanmedian(field.u), np.nanmedian(field.v)], [-0.14, 5.21], rtol=0, atol=0.1)
    defaults = correlate_pair(reference, deformed, CorrelateOptions(step=10))
    assert defaults.meta["prefilter"]["sigma"] == 1.0 and defaults.meta["prefilter"]["aliased"] is True
    chosen = defaults.valid
    assert 60 < chosen.sum() < 0.2 * defaults.meta["n_measurable"] and np.all(field.valid[chosen])
    assert np.median(defaults.zncc[chosen]) > 0.8
    np.testing.assert_allclose([np.median(defaults.u[chosen] - field.u[chosen]),
                                np.median(defaults.v[chosen] - field.v[chosen])], [0, 0], rtol=0, atol=0.01)
    # a seed below --seed-zncc-threshold is not accepted, however the field threshold is set
    with pytest.warns(UserWarning, match="No point could be measured"):
        strict = correlate_pair(reference, deformed, CorrelateOptions(step=10, zncc_threshold=0.4, prefilter_sigma=0,
                                                                     initial_guess="seeded", seed_zncc_threshold=0.7))
    assert all(entry["status"] != "OK" for entry in strict.meta["seed"]["tries"])


def test_star1_curvature_correction_follows_the_wave_better(realdata):
    folder = realdata / "dicchallenge2_star1_disp_nonoise"
    reference = read_image(folder / "DIC_Challenge_Wave_Reference_NoiseFree.tif").data
    deformed = read_image(folder / "DIC_Challenge_Wave_Deformed_NoiseFree.tif").data
    errors = {}
    for label, options in (("affine", {"shape_function": "affine"}),
                           ("corrected", {"curvature_correction": True, "curvature_window": 31}),
                           ("quadratic", {"shape_function": "quadratic"})):
        field = correlate_pair(reference, deformed, CorrelateOptions(subset_size=31, step=10, roi=(0, 150, 2000, 351),
                                                                     **options))
        period = 10 + 0.07 * field.x  # SOURCE.md: v = 0.5 cos(2 pi (y - 250) / p(x))
        zone = field.valid & (period > 100)
        error = field.v - 0.5 * np.cos(2 * np.pi * (field.y - 250) / period)
        errors[label] = float(np.sqrt(np.mean(error[zone] ** 2)))
    # measured RMS v error where p > 100 px: affine 0.0372, corrected (window 31) 0.0096, quadratic 0.0018 px
    # (the affine subset attenuates the wave; the correction restores most of it, the quadratic
    # shape function follows it)
    assert errors["affine"] > 0.03
    assert errors["corrected"] < 0.013
    assert errors["quadratic"] < 0.003


@pytest.mark.parametrize("star, folder, names", [
    (1, "dicchallenge2_star1_disp_nonoise", ("Reference_NoiseFree", "Deformed_NoiseFree")),
    (3, "dicchallenge2_star3_strain_nonoise", ("Reference_Strain", "Deformed_Strain")),
])
def test_the_defaults_on_the_noise_free_stars_beat_the_best_recipe(realdata, star, folder, names):
    # benchmarks/bench_defaults.py --sections real: RMS error vector at x >= 1000 px (periods of 80 px
    # and more), subset 31, step 10. Measured: Star 1 defaults 0.00305 against 0.00308 with
    # --shape-function quadratic --interpolation bspline5 (0.00325 before the quadratic points'
    # model error was corrected); Star 3 0.00374 against 0.00413 (0.00410 before)
    reference, deformed = (read_image(realdata / folder / f"DIC_Challenge_Wave_{name}.tif").data.astype(np.float32)
                           for name in names)

    def rms(**options):
        field = correlate_pair(reference, deformed, CorrelateOptions(subset_size=31, step=10, **options))
        height, width = reference.shape
        chosen = (field.valid & (field.x >= 1000) & (field.x <= width - 32) & (field.y >= 31)
                  & (field.y <= height - 32))
        period = 10 + 0.07 * field.x[chosen]  # SOURCE.md
        phase = 2 * np.pi * (field.y[chosen] - 250) / period
        true_v = 0.5 * np.cos(phase) if star == 1 else 0.05 * period / (2 * np.pi) * np.sin(phase)
        return float(np.sqrt(np.mean(field.u[chosen] ** 2 + (field.v[chosen] - true_v) ** 2)))

    defaults, recipe = rms(), rms(shape_function="quadratic", interpolation="bspline5")
    assert defaults < recipe
    assert defaults < (0.0031 if star == 1 else 0.0039)
