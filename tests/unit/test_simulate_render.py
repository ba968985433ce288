"""Area-coverage rendering against independent references: one disc, overlapping discs, ellipses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dicpipe.simulate.render import disc_square_area, render_coverage
from dicpipe.simulate.speckle import Speckles, make_speckles


def _chords_reference(shapes, *, width, height, samples=20000):
    """Independent per-pixel coverage: for each pixel row, the union of the shapes' chords on
    ``samples`` horizontal lines (midpoint rule in y), their exact overlap with each pixel column.

    ``shapes`` is a list of (cx, cy, qa, qb, qd): the ellipse qa X^2 + 2 qb X Y + qd Y^2 <= 1 around
    (cx, cy) (a disc of radius r has qa = qd = 1/r^2, qb = 0). The chord at height y solves that
    quadratic for X. The midpoint rule's error near a shape's top or bottom (a square-root end)
    is O(h^1.5): with h = 1/20000 px it is below 1e-6 of a pixel area.
    """
    coverage = np.zeros((height, width))
    offsets = (np.arange(samples) + 0.5) / samples - 0.5
    columns = np.arange(width)
    for row in range(height):
        ys = row + offsets
        intervals = []
        for cx, cy, qa, qb, qd in shapes:
            t = ys - cy
            # qa X^2 + 2 qb t X + (qd t^2 - 1) = 0
            disc = (qb * t) ** 2 - qa * (qd * t * t - 1.0)
            root = np.sqrt(np.maximum(disc, 0.0))
            lo = cx + (-qb * t - root) / qa
            hi = cx + (-qb * t + root) / qa
            empty = disc <= 0
            intervals.append((np.where(empty, np.inf, lo), np.where(empty, -np.inf, hi)))
        # Merge the chords of each line: sort by lower end, sweep.
        los = np.stack([i[0] for i in intervals], axis=1)
        his = np.stack([i[1] for i in intervals], axis=1)
        order = np.argsort(los, axis=1)
        los = np.take_along_axis(los, order, axis=1)
        his = np.take_along_axis(his, order, axis=1)
        reach = np.maximum.accumulate(his, axis=1)
        start = los.copy()
        start[:, 1:] = np.maximum(los[:, 1:], reach[:, :-1])  # the part not already covered
        end = his
        left = np.maximum(start[:, :, None], columns - 0.5)
        right = np.minimum(end[:, :, None], columns + 0.5)
        coverage[row] = np.clip(right - left, 0, None).sum(axis=1).mean(axis=0)
    return coverage


def _disc(cx, cy, r):
    return (cx, cy, 1.0 / r**2, 0.0, 1.0 / r**2)


def test_one_disc_matches_the_per_pixel_reference_and_its_area():
    cx, cy, r = 9.37, 8.71, 4.43
    coverage = render_coverage(Speckles(x=np.array([cx]), y=np.array([cy]), radius=np.array([r])),
                               width=20, height=18)
    reference = _chords_reference([_disc(cx, cy, r)], width=20, height=18)
    # Measured: max |difference| 3e-7 (the reference's own error); the requirement is 1e-4.
    np.testing.assert_allclose(coverage, reference, rtol=0, atol=2e-6)
    np.testing.assert_allclose(coverage.sum(), math.pi * r * r, rtol=0, atol=1e-11)
    assert coverage[9, 9] == 1.0 and coverage[0, 0] == 0.0


@pytest.mark.parametrize(("distance", "angle"), [(5.1, 0.93), (1.3, 2.2), (7.9, 0.0), (0.0, 0.0)])
def test_two_overlapping_discs_match_reference_and_lens_formula(distance, angle):
    r1, r2 = 4.37, 3.2
    c1 = np.array([11.3, 10.71])
    c2 = c1 + distance * np.array([math.cos(angle), math.sin(angle)])
    speckles = Speckles(x=np.array([c1[0], c2[0]]), y=np.array([c1[1], c2[1]]), radius=np.array([r1, r2]))
    coverage = render_coverage(speckles, width=24, height=23)
    reference = _chords_reference([_disc(*c1, r1), _disc(*c2, r2)], width=24, height=23)
    np.testing.assert_allclose(coverage, reference, rtol=0, atol=2e-6)  # measured 3e-7
    # Union area = both discs - the lens (closed form), overlaps not counted twice.
    d = distance
    if d <= abs(r1 - r2):
        union = math.pi * max(r1, r2) ** 2
    elif d >= r1 + r2:
        union = math.pi * (r1**2 + r2**2)
    else:
        lens = (r1**2 * math.acos((d * d + r1 * r1 - r2 * r2) / (2 * d * r1))
                + r2**2 * math.acos((d * d + r2 * r2 - r1 * r1) / (2 * d * r2))
                - 0.5 * math.sqrt((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)))
        union = math.pi * (r1**2 + r2**2) - lens
    np.testing.assert_allclose(coverage.sum(), union, rtol=0, atol=1e-11)  # measured 3e-14


def test_identical_and_many_overlapping_discs_are_counted_once():
    speckles = Speckles(x=np.array([6.2, 6.2, 6.2]), y=np.array([5.9, 5.9, 5.9]), radius=np.array([3.3, 3.3, 3.3]))
    coverage = render_coverage(speckles, width=13, height=12)
    np.testing.assert_allclose(coverage.sum(), math.pi * 3.3**2, rtol=0, atol=1e-11)
    rng = np.random.default_rng(11)
    n = 9
    x, y, r = rng.uniform(6, 14, n), rng.uniform(6, 14, n), rng.uniform(1.0, 4.0, n)
    coverage = render_coverage(Speckles(x=x, y=y, radius=r), width=20, height=20)
    reference = _chords_reference([_disc(*a) for a in zip(x, y, r)], width=20, height=20)
    np.testing.assert_allclose(coverage, reference, rtol=0, atol=2e-6)
    assert np.all((coverage >= 0) & (coverage <= 1))


def test_ellipses_match_the_reference():
    rng = np.random.default_rng(5)
    n = 6
    x, y = rng.uniform(7, 15, n), rng.uniform(7, 15, n)
    shapes = np.empty((n, 2, 2))
    references = []
    for i in range(n):
        a, b, theta = rng.uniform(1.5, 4.5), rng.uniform(1.0, 3.0), rng.uniform(0, np.pi)
        rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        shapes[i] = rotation @ np.diag([a, b])
        q = np.linalg.inv(shapes[i] @ shapes[i].T)
        references.append((x[i], y[i], q[0, 0], q[0, 1], q[1, 1]))
    coverage = render_coverage(Speckles(x=x, y=y, radius=np.ones(n), shape=shapes), width=22, height=22)
    reference = _chords_reference(references, width=22, height=22)
    np.testing.assert_allclose(coverage, reference, rtol=0, atol=2e-6)  # measured 3e-7


def test_disc_square_area_closed_cases():
    assert disc_square_area(0.0, 0.0, 3.0, -0.5, 0.5, -0.5, 0.5) == 1.0
    np.testing.assert_allclose(disc_square_area(0.1, -0.05, 0.3, -0.5, 0.5, -0.5, 0.5), math.pi * 0.09,
                               rtol=0, atol=1e-15)
    # A disc centred on the pixel's right edge, larger than the pixel in y: the half inside.
    np.testing.assert_allclose(disc_square_area(0.5, 0.0, 0.4, -0.5, 0.5, -0.5, 0.5), math.pi * 0.16 / 2,
                               rtol=0, atol=1e-15)
    assert disc_square_area(2.0, 2.0, 0.5, -0.5, 0.5, -0.5, 0.5) == 0.0


def test_disc_and_ellipse_paths_agree_on_a_dense_pattern():
    speckles = make_speckles(width=80, height=60, speckle_size=0.05, speckle_spacing=0.04, size_jitter=0.2,
                             margin=4, seed=3)
    shapes = np.zeros((len(speckles), 2, 2))
    shapes[:, 0, 0] = shapes[:, 1, 1] = speckles.radius
    discs = render_coverage(speckles, width=80, height=60)
    ellipses = render_coverage(Speckles(x=speckles.x, y=speckles.y, radius=speckles.radius, shape=shapes),
                               width=80, height=60)
    # Two code paths (closed-form disc areas and circle crossings vs chord integrals and
    # quartic crossings): measured 1e-14 apart.
    np.testing.assert_allclose(discs, ellipses, rtol=0, atol=1e-10)
    assert 0.3 < discs.mean() < 0.95


def test_region_offset_renders_the_same_pixels():
    speckles = make_speckles(width=40, height=30, speckle_size=0.1, speckle_spacing=0.1, margin=6, seed=2)
    whole = render_coverage(speckles, width=50, height=40, x_start=-5, y_start=-5)
    inner = render_coverage(speckles, width=40, height=30)
    np.testing.assert_allclose(whole[5:35, 5:45], inner, rtol=0, atol=1e-13)


def test_progress_is_reported():
    calls = []
    speckles = make_speckles(width=40, height=30, speckle_size=0.1, speckle_spacing=0.1, margin=2, seed=2)
    render_coverage(speckles, width=40, height=30, progress=lambda done, total: calls.append((done, total)))
    assert calls and calls[-1][0] == calls[-1][1]


@pytest.mark.parametrize("discs", [
    [(5.5, 5.5, 0.5)],  # exactly one pixel's inscribed circle
    [(5.0, 5.0, 0.3)],  # centred on a pixel corner, smaller than a pixel
    [(5.5, 5.5, 1.0), (7.5, 5.5, 1.0)],  # tangent
    [(4.5, 4.5, 2.0), (6.5, 4.5, 2.0)],  # crossing points on a pixel side (x = 5.5)
    [(5.0, 5.0, 3.0), (5.0, 5.0, 2.0)],  # concentric
    [(5.5, 5.5, 3.0), (8.5, 5.5, 3.0), (5.5, 8.5, 3.0), (8.5, 8.5, 3.0)],  # crossings on pixel corners
])
def test_degenerate_configurations(discs):
    x, y, r = (np.array(v) for v in zip(*discs))
    coverage = render_coverage(Speckles(x=x, y=y, radius=r), width=14, height=14)
    reference = _chords_reference([_disc(*d) for d in discs], width=14, height=14)
    np.testing.assert_allclose(coverage, reference, rtol=0, atol=2e-6)  # measured <= 1.1e-7
