"""Basic DIC: box-filter ZNCC == matchTemplate, the quadratic peak fit, statuses, accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.correlate.zncc import (_scores_box, _scores_template, _deformed_statistics, basic_dic,
                                    fit_peak, subset_std, zncc_search)
from dicpipe.fields import Status
from tests._patterns import blob_pattern


def blob_image(shape, *, shift=(0.0, 0.0), seed=0, sigma=2.0, density=0.05):
    """Closed-form Gaussian-blob speckle scaled to 0..1000; ``shift`` moves every blob by (u, v) px."""
    image = blob_pattern(shape, shift=shift, seed=seed, sigma=sigma, density=density, margin=10)
    return (1000.0 * image / image.max()).astype(np.float32)


def direct_zncc(reference, deformed, x, y, sx, sy, half):
    """ZNCC by its definition, float64 (the paper's eq. for ZNCC; TM_CCOEFF_NORMED)."""
    f = reference[y - half:y + half + 1, x - half:x + half + 1].astype(np.float64)
    g = deformed[y + sy - half:y + sy + half + 1, x + sx - half:x + sx + half + 1].astype(np.float64)
    f = f - f.mean(); g = g - g.mean()
    return float((f * g).sum() / np.sqrt((f * f).sum() * (g * g).sum()))


@pytest.fixture(scope="module")
def pair():
    reference = blob_image((160, 170), seed=1)
    deformed = blob_image((160, 170), shift=(1.3, -0.6), seed=1)
    return reference, deformed


def test_box_scores_equal_matchtemplate_and_the_definition(pair):
    reference, deformed = pair
    half, radius = 10, 4
    x = np.array([20, 50, 85, 140, 150]); y = np.array([20, 80, 70, 139, 30])
    gx = np.zeros(5, np.int64); gy = np.zeros(5, np.int64)
    template = _scores_template(reference, deformed, x, y, gx, gy, half, radius)
    ref_n = ((reference - reference.mean()) / reference.std()).astype(np.float32)
    def_n64 = (deformed - deformed.mean()).astype(np.float64) / deformed.std()
    sum_g, var_g = _deformed_statistics(def_n64, half)
    def_n = def_n64.astype(np.float32)
    box = _scores_box(ref_n, def_n, sum_g, var_g, x, y, 0, 0, half, radius)
    both = np.isfinite(template) & np.isfinite(box)
    # the point at (150, 30) and (140, 139) have offsets whose subsets leave the image: NaN in both
    np.testing.assert_array_equal(np.isfinite(template), np.isfinite(box))
    assert both.sum() > 300
    # measured max difference 2.4e-7 (matchTemplate works in float32)
    np.testing.assert_allclose(box[both], template[both], rtol=0, atol=1e-5)
    for i, (sy, sx) in enumerate([(0, 0), (-1, 1), (2, -3), (0, 1), (1, 0)]):
        value = direct_zncc(reference, deformed, int(x[i]), int(y[i]), sx, sy, half)
        # measured 0 (box: float64 sums stored as float32) and 1.2e-7 (matchTemplate)
        np.testing.assert_allclose(box[i, sy + radius, sx + radius], value, rtol=0, atol=1e-6)
        np.testing.assert_allclose(template[i, sy + radius, sx + radius], value, rtol=0, atol=1e-5)


def test_search_methods_agree_with_per_point_guesses(pair):
    reference, deformed = pair
    x = np.array([40, 60, 80, 100, 120]); y = np.array([40, 60, 80, 100, 120])
    gx = np.array([0, 1, 1, 2, 0]); gy = np.array([0, -1, 0, -1, 1])
    box, used_box = zncc_search(reference, deformed, x, y, subset_size=21, search_radius=3,
                                guess_x=gx, guess_y=gy, method="box")
    tpl, used_tpl = zncc_search(reference, deformed, x, y, subset_size=21, search_radius=3,
                                guess_x=gx, guess_y=gy, method="template")
    assert (used_box, used_tpl) == ("box", "template")
    np.testing.assert_array_equal(box.shift_x, tpl.shift_x)
    np.testing.assert_array_equal(box.shift_y, tpl.shift_y)
    np.testing.assert_array_equal(box.shift_x, [1, 1, 1, 1, 1])
    np.testing.assert_array_equal(box.shift_y, [-1, -1, -1, -1, -1])
    np.testing.assert_allclose(box.neighbourhood, tpl.neighbourhood, rtol=0, atol=1e-5)


def test_fit_peak_recovers_an_exact_quadratic_and_rejects_non_maxima():
    dy, dx = np.mgrid[-1:2, -1:2].astype(float)
    maximum = 0.9 - 0.2 * (dx - 0.31) ** 2 - 0.1 * (dx - 0.31) * (dy + 0.22) - 0.3 * (dy + 0.22) ** 2
    saddle = 0.9 - 0.2 * dx ** 2 + 0.3 * dy ** 2
    minimum = 0.9 + 0.2 * dx ** 2 + 0.2 * dy ** 2
    far = 0.9 - 0.01 * (dx - 3.0) ** 2 - 0.01 * dy ** 2  # maximum 3 px away
    ox, oy, ok = fit_peak(np.stack([maximum, saddle, minimum, far]))
    np.testing.assert_array_equal(ok, [True, False, False, False])
    # an exact quadratic is fitted exactly (measured 1e-16)
    np.testing.assert_allclose([ox[0], oy[0]], [0.31, -0.22], rtol=0, atol=1e-12)
    assert np.isnan(ox[1:]).all() and np.isnan(oy[1:]).all()


def test_basic_dic_recovers_a_subpixel_shift(pair):
    reference, deformed = pair
    y, x = np.mgrid[20:140:10, 20:150:10]
    result = basic_dic(reference, deformed, x.ravel(), y.ravel(), subset_size=21, search_radius=4,
                       zncc_threshold=0.6)
    assert np.all(result.status == Status.OK)
    # Blobs sigma 2 px, subset 21, 156 points: measured max |error| 0.068 (u) and 0.046 (v) px,
    # mean error +0.0011 / -0.0036 px, RMS end-to-end 0.025 px: the scatter and bias of the 3 x 3
    # quadratic peak fit (Basic DIC's known limit; the paper reports ~0.03 px).
    np.testing.assert_allclose(result.u, 1.3, rtol=0, atol=0.1)
    np.testing.assert_allclose(result.v, -0.6, rtol=0, atol=0.1)
    assert abs(np.mean(result.u) - 1.3) < 0.01 and abs(np.mean(result.v) + 0.6) < 0.01
    assert np.sqrt(np.mean((result.u - 1.3) ** 2 + (result.v + 0.6) ** 2)) < 0.04
    assert np.all(result.zncc > 0.95)


def test_statuses_edge_and_low_correlation(pair):
    reference, deformed = pair
    x = np.array([60, 90]); y = np.array([60, 90])
    # true shift (1.3, -0.6): with radius 1 the peak is at offset +1 in x, the window's edge
    edge = basic_dic(reference, deformed, x, y, subset_size=21, search_radius=1, zncc_threshold=0.6)
    np.testing.assert_array_equal(edge.status, [Status.PEAK_ON_SEARCH_EDGE] * 2)
    assert np.isnan(edge.u).all() and np.isnan(edge.v).all()
    unrelated = blob_image(reference.shape, seed=99)
    low = basic_dic(reference, unrelated, x, y, subset_size=21, search_radius=3, zncc_threshold=0.99)
    assert np.all(np.isin(low.status, [Status.LOW_CORRELATION, Status.PEAK_ON_SEARCH_EDGE]))
    assert np.isnan(low.u).all()


def test_offsets_whose_subset_leaves_the_image_are_never_evaluated(pair):
    reference, deformed = pair
    x, y = np.array([10]), np.array([80])  # subset columns 0..20: any shift sx < 0 leaves the image
    gx = gy = np.zeros(1, np.int64)
    for scores in (_scores_template(reference, deformed, x, y, gx, gy, 10, 3),):
        assert np.isnan(scores[0, :, :3]).all() and np.isfinite(scores[0, :, 3:]).all()
    # the true shift (+1.3, -0.6) has its 3 x 3 neighbourhood inside, so both paths measure it
    for method in ("box", "template"):
        result = basic_dic(reference, deformed, x, y, subset_size=21, search_radius=3,
                           zncc_threshold=0.6, method=method)
        assert result.status[0] == Status.OK
    # a shift of -1.3 would need the missing offsets: the peak is on the valid window's edge
    left = blob_image(reference.shape, shift=(-1.3, 0.0), seed=1)
    result = basic_dic(reference, left, x, y, subset_size=21, search_radius=3, zncc_threshold=0.6)
    assert result.status[0] == Status.PEAK_ON_SEARCH_EDGE


def test_subset_std_equals_numpy(pair):
    reference, _ = pair
    x = np.array([15, 77, 150]); y = np.array([15, 99, 140])
    expected = [reference[r - 7:r + 8, c - 7:c + 8].astype(np.float64).std() for c, r in zip(x, y)]
    # measured 2.6e-14 relative (float64 integral images of the mean-removed image)
    np.testing.assert_allclose(subset_std(reference, x, y, 15), expected, rtol=1e-9, atol=0)


def test_box_scores_do_not_depend_on_the_number_of_threads(pair):
    """The box search's offsets shared among threads give the same bits as one thread.

    Points near the border and a non-zero guess make some offsets leave the deformed image
    (the product is then zero outside the partner's part, the score NaN).
    """
    reference, deformed = pair
    half, radius = 10, 4
    x = np.array([11, 50, 85, 140, 158, 12]); y = np.array([11, 80, 70, 148, 30, 140])
    ref_n = ((reference - reference.mean()) / reference.std()).astype(np.float32)
    def_n64 = (deformed - deformed.mean()).astype(np.float64) / deformed.std()
    sum_g, var_g = _deformed_statistics(def_n64, half)
    def_n = def_n64.astype(np.float32)
    for shift in ((0, 0), (3, -2), (-7, 5)):
        one = _scores_box(ref_n, def_n, sum_g, var_g, x, y, *shift, half, radius)
        assert np.isnan(one).any() and np.isfinite(one).sum() > 200
        for workers in (2, 3, 81):
            many = _scores_box(ref_n, def_n, sum_g, var_g, x, y, *shift, half, radius, workers=workers)
            assert np.array_equal(one, many, equal_nan=True)


def test_basic_dic_does_not_depend_on_the_thread_budget(pair):
    from dicpipe.threads import thread_budget

    reference, deformed = pair
    y, x = (grid.ravel() for grid in np.mgrid[12:148:4, 12:158:4])
    results = []
    for threads in (1, 2, 3):
        with thread_budget(threads):
            results.append(basic_dic(reference, deformed, x, y, subset_size=21, search_radius=3,
                                     zncc_threshold=0.5, method="box"))
    assert np.count_nonzero(results[0].status == 0) > 0.8 * x.size
    for other in results[1:]:
        for name in ("u", "v", "zncc", "status"):
            assert np.array_equal(getattr(results[0], name), getattr(other, name), equal_nan=True)


def test_fit_peak_does_not_depend_on_the_chunk_or_the_thread_count():
    """Each point's fit is the same bits alone, in any chunk and with any BLAS thread count."""
    from dicpipe.threads import thread_budget

    rng = np.random.default_rng(3)
    dy, dx = np.mgrid[-1:2, -1:2]
    centres = rng.uniform(-0.5, 0.5, size=(20_001, 2))
    values = (1 - (dx - centres[:, 0, None, None]) ** 2 - 2 * (dy - centres[:, 1, None, None]) ** 2
              + 1e-3 * rng.standard_normal((20_001, 3, 3)))
    with thread_budget(1):
        whole = fit_peak(values)
    assert whole[2].mean() > 0.99
    with thread_budget(2):
        assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(whole, fit_peak(values)))
    for start, stop in ((0, 1), (5, 12), (19_990, 20_001)):
        part = fit_peak(values[start:stop])
        assert all(np.array_equal(a[start:stop], b, equal_nan=True) for a, b in zip(whole, part))
