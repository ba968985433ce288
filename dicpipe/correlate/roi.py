"""Regions to measure beyond a rectangle: a polygon, a mask file, the specimen found automatically.

``--roi-polygon "X,Y X,Y ..."`` gives the vertices in image coordinates
(docs/conventions.md: the centre of the top-left pixel is (0, 0), y down). A pixel is in
the polygon when its centre is inside it or on its boundary (even-odd rule, so a
self-crossing outline keeps the areas it encloses an odd number of times). The polygon,
a ``--mask`` image and ``--auto-mask`` (:mod:`dicpipe.correlate.automask`) combine into
one mask (a pixel must be in every one given), which goes to
:func:`~dicpipe.correlate.pipeline.correlate_pair` as its ``mask``.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dicpipe.errors import ParameterError

_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
# a point closer than this to an edge (px) is on the boundary
_ON_EDGE = 1e-9


def parse_polygon(text: str) -> np.ndarray:
    """Vertices ``"X,Y X,Y ..."`` (spaces between vertices, a comma inside each) as an array (K, 2).

    Raises
    ------
    ParameterError
        For fewer than 3 vertices, or a vertex that is not two finite numbers.
    """
    vertices = []
    for token in str(text).replace(";", " ").split():
        parts = token.split(",")
        if len(parts) != 2 or not all(_NUMBER.match(part.strip()) for part in parts):
            msg = f"--roi-polygon vertex {token!r} is not two numbers X,Y (vertices are separated by spaces)."
            raise ParameterError(msg)
        vertices.append((float(parts[0]), float(parts[1])))
    if len(vertices) < 3:
        msg = f"--roi-polygon needs at least 3 vertices 'X,Y X,Y X,Y', not {len(vertices)} ({text!r})."
        raise ParameterError(msg)
    return np.array(vertices, float)


def _on_segment(px: np.ndarray, py: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    dx, dy = b[0] - a[0], b[1] - a[1]
    length2 = dx * dx + dy * dy
    if length2 == 0.0:
        return np.hypot(px - a[0], py - a[1]) <= _ON_EDGE
    t = np.clip(((px - a[0]) * dx + (py - a[1]) * dy) / length2, 0.0, 1.0)
    return np.hypot(px - (a[0] + t * dx), py - (a[1] + t * dy)) <= _ON_EDGE


def polygon_mask(vertices: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The pixels whose centre lies inside the polygon or on its boundary (even-odd rule).

    Parameters
    ----------
    vertices : ndarray, shape (K, 2)
        ``(x, y)`` of the vertices in order; the last joins the first.
    shape : (height, width)

    Returns
    -------
    ndarray of bool, shape ``shape``

    Examples
    --------
    >>> int(polygon_mask(np.array([[0, 0], [10, 0], [0, 10]]), (20, 20)).sum())  # x + y <= 10, x, y >= 0
    66
    """
    height, width = shape
    vertices = np.asarray(vertices, float)
    mask = np.zeros((height, width), bool)
    col0 = max(0, int(np.ceil(vertices[:, 0].min())))
    col1 = min(width - 1, int(np.floor(vertices[:, 0].max())))
    row0 = max(0, int(np.ceil(vertices[:, 1].min())))
    row1 = min(height - 1, int(np.floor(vertices[:, 1].max())))
    if col0 > col1 or row0 > row1:
        return mask
    py, px = np.mgrid[row0:row1 + 1, col0:col1 + 1].astype(float)
    inside = np.zeros(px.shape, bool)
    edge = np.zeros(px.shape, bool)
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0)):
        crosses = (a[1] > py) != (b[1] > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = a[0] + (py - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        inside ^= crosses & (px < x_cross)
        edge |= _on_segment(px, py, a, b)
    mask[row0:row1 + 1, col0:col1 + 1] = inside | edge
    return mask


def checked_polygon_mask(vertices: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """:func:`polygon_mask`, refused with one sentence when it holds no pixel of the image."""
    mask = polygon_mask(vertices, shape)
    if not mask.any():
        height, width = shape
        msg = (f"--roi-polygon holds no pixel centre of the {width} x {height} px image (its vertices span "
               f"x {vertices[:, 0].min():g}..{vertices[:, 0].max():g}, y {vertices[:, 1].min():g}.."
               f"{vertices[:, 1].max():g}; pixel centres are at x 0..{width - 1}, y 0..{height - 1}).")
        raise ParameterError(msg)
    return mask


@dataclass(frozen=True)
class BuiltMask:
    """The mask a run measures in, and what it is made of.

    Attributes
    ----------
    data : ndarray of float32, shape (H, W)
        Non-zero = measure (what ``correlate_pair`` takes as ``mask``).
    sha256 : str
        The mask file's checksum when it is a file alone, else the SHA-256 of the mask's
        pixels and its recipe (so a resume key changes when the mask does).
    record : dict
        For ``meta["inputs"]["mask"]``: ``path`` and ``sha256``, and for a mask made here
        ``polygon`` (the vertices) and ``auto_mask`` (what :func:`find_specimen` masked).
    summary : str or None
        The line reported on stderr (auto-mask only).
    """

    data: np.ndarray
    sha256: str
    record: dict
    summary: str | None = None


@dataclass(frozen=True)
class MaskSpec:
    """What the command line asked for: a mask file, a polygon, the automatic specimen mask."""

    file: Path | None = None
    polygon: tuple[tuple[float, float], ...] | None = None
    auto: bool = False

    @classmethod
    def from_options(cls, mask: Path | None, roi_polygon: str | None, auto_mask: bool) -> "MaskSpec | None":
        """From ``--mask``, ``--roi-polygon`` and ``--auto-mask``; None when none is given."""
        if mask is None and roi_polygon is None and not auto_mask:
            return None
        polygon = None if roi_polygon is None else tuple(map(tuple, parse_polygon(roi_polygon).tolist()))
        return cls(file=None if mask is None else Path(mask), polygon=polygon, auto=bool(auto_mask))

    def build(self, reference: np.ndarray, deformed=None, options=None) -> BuiltMask:
        """The combined mask for a reference image (``deformed``: an array or a loader, for ``auto``).

        Raises
        ------
        ParameterError
            A mask file of another size or empty, a polygon outside the image, or a
            combination that leaves no pixel.
        """
        shape = np.asarray(reference).shape
        combined = np.ones(shape, bool)
        record: dict = {}
        file_image = None
        if self.file is not None:
            file_image = read_mask_file(self.file, shape)
            combined &= file_image.data != 0
            record.update(path=str(self.file), sha256=file_image.sha256)
        if self.polygon is not None:
            combined &= checked_polygon_mask(np.array(self.polygon, float), shape)
            record["polygon"] = [list(vertex) for vertex in self.polygon]
        summary = None
        if self.auto:
            from dicpipe.correlate.automask import describe_specimen, find_specimen

            image = deformed() if callable(deformed) else deformed
            specimen, info = find_specimen(reference, image, options, mask=combined)
            combined &= specimen
            record["auto_mask"] = info
            summary = describe_specimen(info)
        if not combined.any():
            msg = "The mask options given together leave no pixel to measure."
            raise ParameterError(msg)
        if self.polygon is None and not self.auto:
            return BuiltMask(file_image.data, file_image.sha256, record)
        data = combined.astype(np.float32)
        recipe = json.dumps(record, sort_keys=True, default=str).encode("utf-8")
        digest = hashlib.sha256(np.packbits(combined).tobytes() + recipe).hexdigest()
        record = {"path": record.get("path"), "sha256": digest, **{k: v for k, v in record.items()
                                                                     if k not in ("path", "sha256")}}
        if file_image is not None:
            record["file_sha256"] = file_image.sha256
        return BuiltMask(data, digest, record, summary)


def read_mask_file(path: Path, shape: tuple[int, int]):
    from dicpipe.io.images import read_image

    image = read_image(path)
    if image.shape != tuple(shape):
        msg = (f"Mask {path} is {image.shape[1]} x {image.shape[0]} px but the images are "
               f"{shape[1]} x {shape[0]} px; they must be the same size.")
        raise ParameterError(msg)
    if not image.data.any():
        msg = f"Mask {path} is empty (no non-zero pixel), so there is nothing to measure."
        raise ParameterError(msg)
    return image
