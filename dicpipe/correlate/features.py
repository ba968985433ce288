"""A feature-based initial guess: one global affine map from matched keypoints.

Subset searches find only translations. A large rotation (the OpenCorr 170 degree
pair, for instance) defeats both the integer search and the whole-image seed search,
because a rotated subset does not look like the reference subset. Keypoint
descriptors are (mostly) rotation invariant: ORB keypoints (Rublee et al. 2011) are
detected in both images, matched by Hamming distance with Lowe's ratio test (Lowe
2004), and an affine map ``x' = A x + b`` is fitted to the matches by RANSAC
(Fischler & Bolles 1981; ``cv2.estimateAffine2D``). The map gives every point of
interest ``u, v`` and the four displacement gradients, the starting point of IC-GN.

The map is global: it is a good guess where the deformation is close to one affine map
(rigid motions, homogeneous strain). Elsewhere it starts the points near the matches
correctly and the propagation (:mod:`dicpipe.correlate.seeds`) carries on from them.

References
----------
E. Rublee, V. Rabaud, K. Konolige, G. Bradski, "ORB: an efficient alternative to SIFT or
SURF", ICCV 2011, doi:10.1109/ICCV.2011.6126544.
D. G. Lowe, "Distinctive image features from scale-invariant keypoints", IJCV 60 (2004) 91,
doi:10.1023/B:VISI.0000029664.99615.94.
M. A. Fischler, R. C. Bolles, "Random sample consensus", Comm. ACM 24 (1981) 381,
doi:10.1145/358669.358692.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_MAX_FEATURES = 4000
DEFAULT_RATIO = 0.8
DEFAULT_RANSAC_THRESHOLD = 2.0  # px
MIN_INLIERS = 12


@dataclass(frozen=True)
class AffineGuess:
    """A global affine map ``x' = matrix @ (x, y) + offset`` found from matched features.

    Attributes
    ----------
    matrix : ndarray, shape (2, 2)
        The linear part (the deformation gradient ``F = I + grad u``).
    offset : ndarray, shape (2,)
        Translation (px).
    n_keypoints : tuple of int
        Keypoints detected in the reference and in the deformed image.
    n_matches : int
        Matches passing the ratio test.
    n_inliers : int
        RANSAC inliers.
    ok : bool
        False when too few matches or inliers were found (then ``matrix`` is NaN).
    """

    matrix: np.ndarray
    offset: np.ndarray
    n_keypoints: tuple[int, int]
    n_matches: int
    n_inliers: int
    ok: bool

    def params_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``[u, v, dudx, dudy, dvdx, dvdy]`` of the map at points ``(x, y)``, shape (K, 6)."""
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        a = self.matrix
        params = np.empty((x.size, 6))
        params[:, 0] = (a[0, 0] - 1.0) * x + a[0, 1] * y + self.offset[0]
        params[:, 1] = a[1, 0] * x + (a[1, 1] - 1.0) * y + self.offset[1]
        params[:, 2:] = [a[0, 0] - 1.0, a[0, 1], a[1, 0], a[1, 1] - 1.0]
        return params

    def as_meta(self) -> dict:
        return {"matrix": self.matrix.tolist() if self.ok else None,
                "offset": self.offset.tolist() if self.ok else None,
                "n_keypoints": list(self.n_keypoints), "n_matches": self.n_matches,
                "n_inliers": self.n_inliers, "ok": self.ok}


def _to_uint8(image: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    values = image[mask] if mask is not None and mask.any() else image
    low, high = np.percentile(values, [0.5, 99.5])
    scale = 255.0 / max(float(high - low), 1e-12)
    return np.clip((image - low) * scale, 0, 255).astype(np.uint8)


def feature_affine(reference: np.ndarray, deformed: np.ndarray, *, reference_mask: np.ndarray | None = None,
                   max_features: int = DEFAULT_MAX_FEATURES, ratio: float = DEFAULT_RATIO,
                   ransac_threshold: float = DEFAULT_RANSAC_THRESHOLD, seed: int = 0) -> AffineGuess:
    """Fit one affine map reference -> deformed to matched ORB keypoints (RANSAC).

    Parameters
    ----------
    reference, deformed : ndarray, shape (H, W)
        Grayscale images (any real dtype); each is scaled to 8 bits between its 0.5th
        and 99.5th percentiles for the detector, which makes the match insensitive to
        brightness and contrast.
    reference_mask : ndarray of bool, optional
        Where keypoints may be taken in the reference (the ROI and mask of the points).
    max_features : int
        ORB keypoints per image.
    ratio : float
        Lowe's ratio test: the best match must be closer than ``ratio`` times the second.
    ransac_threshold : float
        RANSAC inlier distance (px).
    seed : int
        Seed of OpenCV's random generator (RANSAC), for repeatable results.

    Returns
    -------
    AffineGuess
        ``ok`` is False (and the map NaN) with fewer than 12 inliers.
    """
    import cv2  # OpenCV deferred: the CLI's --help and usage errors load no numerical library

    cv2.setRNGSeed(int(seed))
    reference = np.asarray(reference, dtype=np.float32)
    deformed = np.asarray(deformed, dtype=np.float32)
    detector = cv2.ORB_create(int(max_features))
    mask8 = None if reference_mask is None else (np.asarray(reference_mask) != 0).astype(np.uint8) * 255
    keys_ref, desc_ref = detector.detectAndCompute(_to_uint8(reference, None if mask8 is None else mask8 > 0),
                                                   mask8)
    keys_def, desc_def = detector.detectAndCompute(_to_uint8(deformed, None), None)
    counts = (len(keys_ref), len(keys_def))
    failed = AffineGuess(matrix=np.full((2, 2), np.nan), offset=np.full(2, np.nan), n_keypoints=counts,
                         n_matches=0, n_inliers=0, ok=False)
    if desc_ref is None or desc_def is None or len(keys_ref) < 2 or len(keys_def) < 2:
        return failed
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(desc_ref, desc_def, k=2)
    good = [pair[0] for pair in pairs if len(pair) == 2 and pair[0].distance < ratio * pair[1].distance]
    if len(good) < MIN_INLIERS:
        return AffineGuess(matrix=failed.matrix, offset=failed.offset, n_keypoints=counts,
                           n_matches=len(good), n_inliers=0, ok=False)
    source = np.float32([keys_ref[m.queryIdx].pt for m in good])
    target = np.float32([keys_def[m.trainIdx].pt for m in good])
    # OpenCV keypoint coordinates are (column, row) with the centre of the first pixel at
    # (0, 0), as in docs/conventions.md.
    affine, inliers = cv2.estimateAffine2D(source, target, method=cv2.RANSAC,
                                           ransacReprojThreshold=float(ransac_threshold), maxIters=5000,
                                           confidence=0.999)
    n_inliers = 0 if inliers is None else int(np.count_nonzero(inliers))
    if affine is None or n_inliers < MIN_INLIERS or not np.all(np.isfinite(affine)):
        return AffineGuess(matrix=failed.matrix, offset=failed.offset, n_keypoints=counts,
                           n_matches=len(good), n_inliers=n_inliers, ok=False)
    return AffineGuess(matrix=np.asarray(affine[:, :2], np.float64), offset=np.asarray(affine[:, 2], np.float64),
                       n_keypoints=counts, n_matches=len(good), n_inliers=n_inliers, ok=True)
