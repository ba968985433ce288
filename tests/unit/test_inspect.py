"""dicpipe.inspect: speckle size, aliasing, noise and the recommended subset, on images of known make."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate import CorrelateOptions, correlate_pair
from dicpipe.correlate.autochoice import ALIASED_ENERGY_FRACTION, choose_prefilter
from dicpipe.inspect import inspect_images, nyquist_energy_fraction, speckle_size
from dicpipe.io.images import read_image
from dicpipe.simulate import simulate_from_options, simulate_pair
from tests._patterns import blob_pattern


@pytest.mark.parametrize("sigma", [1.5, 2.0, 3.0])
def test_speckle_size_of_gaussian_blobs_is_the_autocorrelation_width(sigma):
    # measured: 5.07 / 6.72 / 9.61 px against 3.33 s = 5.00 / 6.66 / 9.99
    blobs = blob_pattern((300, 300), sigma=sigma, density=0.3 / sigma ** 2)
    assert speckle_size(blobs)["mean"] == pytest.approx(2 * np.sqrt(2 * np.log(2)) * np.sqrt(2) * sigma, rel=0.06)


def test_speckle_size_grows_with_the_simulators_discs():
    # measured: 6.83 px for 10 px discs, 9.30 px for 15 px discs (blur 1 px, spacing = diameter)
    small = simulate_from_options(width=500, speckle_size=0.02, speckle_spacing=0.02, blur_sigma=1.0, seed=2).reference
    large = simulate_from_options(width=500, speckle_size=0.03, speckle_spacing=0.03, blur_sigma=1.0, seed=2).reference
    assert speckle_size(small.astype(float))["mean"] == pytest.approx(6.8, abs=0.5)
    assert speckle_size(large.astype(float))["mean"] == pytest.approx(9.3, abs=0.7)


def test_the_papers_hard_discs_are_aliased_and_blurred_images_are_not():
    # measured: paper-500 2.8 % of the energy near Nyquist; blur 1 px 0.0005 %; white noise 36 %
    paper = simulate_pair(preset="paper-500", seed=1).reference.astype(float)
    blurred = simulate_from_options(width=512, speckle_size=0.016, speckle_spacing=0.016, blur_sigma=1.0, seed=1).reference
    assert nyquist_energy_fraction(paper) > 2 * ALIASED_ENERGY_FRACTION
    assert nyquist_energy_fraction(blurred.astype(float)) < ALIASED_ENERGY_FRACTION / 100
    assert choose_prefilter(paper)["sigma"] == 1.0
    assert choose_prefilter(blurred.astype(float))["sigma"] == 0.0
    assert "no prefilter" in choose_prefilter(blurred.astype(float))["reason"]


@pytest.mark.parametrize("noise", [2.0, 5.0])
def test_noise_floor_and_recommended_subset_match_the_measured_random_error(noise):
    # measured: sigma estimates 2.28 / 5.12 (true 2 / 5); correlated std / predicted median at
    # the recommended subset (21 / 35 px) 0.89 / 0.87, and the std below the 0.01 px target
    pair = simulate_from_options(width=400, speckle_size=0.025, speckle_spacing=0.025, blur_sigma=1.0, noise_sigma=noise,
                         bit_depth=8, field="translation", field_params={"u": 0.3, "v": -0.2}, seed=3)
    reference, deformed = pair.reference.astype(float), pair.deformed.astype(float)
    report = inspect_images(reference, deformed, target_std=0.01)
    assert report["noise"]["sigma"] == pytest.approx(noise, rel=0.2)
    assert report["aliasing"]["aliased"] is False
    size = report["recommended_subset"]["subset_size"]
    field = correlate_pair(reference.astype(np.float32), deformed.astype(np.float32),
                           CorrelateOptions(subset_size=size, step=size // 2))
    measured = max(np.std(field.u[field.valid]), np.std(field.v[field.valid]))
    predicted = inspect_images(reference, deformed, target_std=0.01, subset_size=size)["noise_floor"]["std_median"]
    assert 0.7 < measured / predicted < 1.1
    assert measured < 0.01


def test_a_smaller_target_asks_for_a_larger_subset():
    pair = simulate_from_options(width=400, speckle_size=0.025, speckle_spacing=0.025, blur_sigma=1.0, noise_sigma=5.0,
                         bit_depth=8, seed=3)
    loose = inspect_images(pair.reference.astype(float), target_std=0.02)["recommended_subset"]
    tight = inspect_images(pair.reference.astype(float), target_std=0.005)["recommended_subset"]
    assert tight["subset_size"] > loose["subset_size"]
    assert tight["std_p90"] <= 0.005
    assert inspect_images(pair.reference.astype(float), target_std=1e-6)["recommended_subset"]["subset_size"] is None


@pytest.mark.realdata
@pytest.mark.parametrize("folder, name, true_noise", [
    ("dicchallenge1_sample3_translation", "Sample3 Reference.tif", 1.08),
    ("dicchallenge2_star1_disp_nonoise", "DIC_Challenge_Wave_Reference_NoiseFree.tif", None),
    ("opencorr_speckle_affine", "Pattern_1.bmp", None),
    ("dicchallenge1_sample12_openhole_cfrp", "oht_cfrp_00.tiff", None),
])
def test_camera_and_challenge_images_are_not_aliased(realdata, folder, name, true_noise):
    # measured Nyquist-band shares: Sample 3 0.09 %, Star 1 0.01 %, OpenCorr Pattern 1 0.08 %
    # and Sample 12 0.52 % (the highest of the real sets); speckle sizes 9.2, 4.6, 4.0, 4.9 px
    # (Sample 12 only after the local mean is removed: its background made it 234 px); Sample 3's noise estimate 2.56 grey
    # levels against 1.08 from its zero-shift frame (fine speckle raises it, docs/defaults.md)
    image = read_image(realdata / folder / name).data.astype(float)
    report = inspect_images(image)
    assert report["aliasing"]["nyquist_energy_fraction"] < ALIASED_ENERGY_FRACTION / 2
    assert report["aliasing"]["sigma"] == 0.0
    assert 2.0 < report["speckle_size_px"]["mean"] < 15.0
    if true_noise is not None:
        assert true_noise <= report["noise"]["sigma"] < 3 * true_noise
