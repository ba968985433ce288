"""The noise bound: hand-computed gradient sums, and noise estimates on synthetic pairs."""

from __future__ import annotations

import numpy as np

from dicpipe.score.noise import estimate_noise_from_pair, estimate_noise_sigma, predicted_displacement_std


def test_predicted_std_by_hand():
    # f = 3 x + 2 y: gradients 3 and 2 everywhere (np.gradient is exact for a plane)
    rows, cols = np.mgrid[0:40, 0:50].astype(float)
    image = 3.0 * cols + 2.0 * rows
    std_u, std_v = predicted_displacement_std(image, np.array([20.0]), np.array([15.0]), subset_size=11,
                                              noise_sigma=2.0)
    n = 11 * 11
    np.testing.assert_allclose(std_u, np.sqrt(2) * 2.0 / np.sqrt(n * 9.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(std_v, np.sqrt(2) * 2.0 / np.sqrt(n * 4.0), rtol=0, atol=1e-12)


def _speckle(rng, shape, blur=2.0):
    import cv2

    base = cv2.GaussianBlur(rng.uniform(0, 255, shape), (0, 0), blur)
    return (base - base.mean()) / base.std() * 40 + 128


def test_pair_estimate_recovers_the_noise_of_an_integer_shift():
    rng = np.random.default_rng(5)
    clean = _speckle(rng, (200, 220))
    sigma = 1.5
    reference = clean[:, :217] + rng.normal(0, sigma, (200, 217))
    # the material at x in the reference is at x + 3 in the deformed image: deformed[:, j] = clean[:, j - 3]
    deformed = np.concatenate([np.zeros((200, 3)), clean[:, :214]], axis=1) + rng.normal(0, sigma, (200, 217))
    y, x = np.mgrid[30:170:10, 30:180:10].astype(float)
    u = np.full(x.shape, 3.0)
    v = np.zeros(x.shape)
    estimate = estimate_noise_from_pair(reference, deformed, x, y, u, v, subset_size=21)
    # measured: 1.50 for sigma 1.5 (9.9 if the registration is 1 px off)
    np.testing.assert_allclose(estimate, sigma, rtol=0, atol=0.1)
    # a single image: smooth speckle (blur 2 px) is told apart from the noise; measured 1.52
    np.testing.assert_allclose(estimate_noise_sigma(reference), sigma, rtol=0, atol=0.3)
