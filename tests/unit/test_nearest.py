"""dicpipe.correlate.nearest against SciPy's Euclidean feature transform."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from dicpipe.correlate.nearest import nearest_marked


@pytest.mark.parametrize("seed", range(40))
def test_nearest_marked_is_scipys_feature_transform_within_the_radius(seed):
    rng = np.random.default_rng(seed)
    rows, cols = (int(v) for v in rng.integers(3, 45, 2))
    radius = int(rng.integers(1, 6))
    if seed % 2:  # a sparse search lattice, as Extended DIC's search uses, with failed points
        rr, cc = np.mgrid[0:rows, 0:cols]
        marked = (rr % radius == radius // 2) & (cc % radius == radius // 2) & (rng.random((rows, cols)) < 0.8)
    else:  # any pattern
        marked = rng.random((rows, cols)) < rng.uniform(0.02, 0.5)
    if not marked.any():
        marked[rows // 2, cols // 2] = True
    distance, (near_row, near_col) = distance_transform_edt(~marked, return_indices=True)
    expected = np.where(distance <= radius, near_row * cols + near_col, -1)
    np.testing.assert_array_equal(nearest_marked(marked, radius), expected)
