"""Reading and writing images: the one place where images become float32 arrays.

Readers accept grayscale TIFF (8/16-bit integer or float), PNG, BMP and JPEG.
Colour images are converted to gray (with a warning). 16-bit data keep their full
depth. Float images must be finite.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dicpipe.errors import InputFileError, ParameterError
from dicpipe.io.inputs import check_input_file

_TIFF_SUFFIXES = {".tif", ".tiff"}


@dataclass(frozen=True)
class Image:
    """A grayscale image read from a file.

    Attributes
    ----------
    data : ndarray of float32, shape (height, width)
        Grey levels, in the file's own units (0..255 for 8-bit, 0..65535 for 16-bit).
    bit_depth : int or None
        8 or 16 for integer images, None for float images.
    path : str
        The file it came from.
    sha256 : str
        Checksum of the file's bytes.
    """

    data: np.ndarray
    bit_depth: int | None
    path: str
    sha256: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape  # type: ignore[return-value]


def sha256_file(path: str | os.PathLike) -> str:
    """Return the hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def check_image_array(image, what: str, *, min_side: int = 1,
                      error: type[Exception] = ParameterError) -> np.ndarray:
    """Check that ``image`` is a 2-D array of finite grey levels; return it as an array.

    The one check behind every entry point that takes an image (``read_image``,
    ``correlate_pair``, ``icgn.prepare_reference`` and ``refine_points``,
    ``interp.build_interpolant``): each names its own input in ``what``.

    Parameters
    ----------
    image : array_like
    what : str
        How the message names the image, e.g. ``"reference image"``.
    min_side : int
        Smallest number of rows and of columns accepted.
    error : exception class
        Raised with one sentence (``ParameterError`` for arrays, ``InputFileError`` for files).

    Returns
    -------
    ndarray
        ``np.asarray(image)``, unchanged in type (callers convert as they need).
    """
    array = np.asarray(image)
    if array.ndim != 2:
        msg = f"The {what} must be 2-D (one grey level per pixel), not of shape {array.shape}."
        raise error(msg)
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)
            or array.dtype == np.bool_):
        msg = f"The {what} must hold numbers, not {array.dtype}."
        raise error(msg)
    if min(array.shape) < min_side:
        msg = (f"The {what} is only {array.shape[1]} x {array.shape[0]} px; at least {min_side} x {min_side} "
               f"is needed.")
        raise error(msg)
    if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
        bad = int(np.count_nonzero(~np.isfinite(array)))
        msg = f"The {what} holds {bad} NaN or infinite pixel values."
        raise error(msg)
    return array


def _to_gray(array: np.ndarray, path: Path, *, bgr: bool) -> np.ndarray:
    """Reduce an (H, W, C) array to gray with ITU-R BT.601 weights."""
    channels = array.shape[2]
    if channels == 1:
        return array[:, :, 0]
    rgb = array[:, :, :3].astype(np.float64)
    if bgr:
        rgb = rgb[:, :, ::-1]
    if np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 1], rgb[..., 2]):
        return array[:, :, 0]  # gray stored as colour: the grey levels exactly, not weighted sums
    warnings.warn(f"{path}: colour image converted to gray (BT.601 weights).", stacklevel=3)
    return rgb @ np.array([0.299, 0.587, 0.114])


# The largest image read, in pixels: OpenCV's own default limit (CV_IO_MAX_IMAGE_PIXELS), applied
# to every format from the size its header declares, before any pixel is decoded.
MAX_IMAGE_PIXELS = 1 << 30


def _check_declared_size(path: Path, width: int, height: int, itemsize: int | None = None,
                         samples: int = 1) -> None:
    pixels = int(width) * int(height)
    if pixels <= MAX_IMAGE_PIXELS:
        return
    need = "" if itemsize is None else f", {pixels * (itemsize * samples + 4) / 2**30:.1f} GiB to read"
    msg = (f"Image {path} declares {width} x {height} px ({pixels:,} px{need}), more than the "
           f"{MAX_IMAGE_PIXELS:,} px dicpipe reads; crop or bin it first.")
    raise InputFileError(msg)


def _check_header_size(path: Path) -> None:
    """The size a PNG or BMP header declares, checked before OpenCV allocates it."""
    with open(path, "rb") as handle:
        head = handle.read(32)
    if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
        _check_declared_size(path, int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"))
    elif head.startswith(b"BM") and len(head) >= 26:
        width = int.from_bytes(head[18:22], "little", signed=True)
        height = int.from_bytes(head[22:26], "little", signed=True)
        _check_declared_size(path, abs(width), abs(height))


def _read_tiff_page(tif, path: Path) -> np.ndarray:
    """The one image of a TIFF: refused if it holds several, or declares a size too large to read."""
    pages = tif.pages
    full = [k for k in range(len(pages)) if not getattr(pages[k], "is_reduced", False)]
    if len(full) > 1:
        msg = (f"Image {path} is a multi-page TIFF ({len(full)} images); give one image per file "
               f"(or give the stack as correlate's only input to measure its pages as a sequence).")
        raise InputFileError(msg)
    page = pages[0]
    itemsize = page.dtype.itemsize if page.dtype is not None else None
    samples = int(page.samplesperpixel) * max(1, int(getattr(page, "imagedepth", 1)))
    _check_declared_size(path, page.imagewidth, page.imagelength, itemsize, samples)
    return page.asarray()


def gray_levels(array: np.ndarray, source: str | os.PathLike, *, bgr: bool) -> tuple[np.ndarray, int | None]:
    """Decoded pixels as float32 grey levels and their bit depth: the rules of :func:`read_image`.

    Shared by still images, the pages of a TIFF stack and the frames of a video
    (:mod:`dicpipe.io.frames`), so that every input is converted to gray the same way.

    Parameters
    ----------
    array : ndarray, shape (H, W) or (H, W, C) with C in 1, 3, 4
        The pixels as decoded.
    source : str or path-like
        How messages name the input (a path, or ``path#N`` for a frame).
    bgr : bool
        The channels are in OpenCV's blue-green-red order.

    Returns
    -------
    data : ndarray of float32, shape (H, W)
    bit_depth : int or None
        8 or 16 for integer pixels, None for float.

    Raises
    ------
    InputFileError
        For a shape or pixel type that is not a grayscale or colour image, or non-finite values.
    """
    path = Path(str(source))
    array = np.asarray(array)
    source_dtype = array.dtype
    if array.ndim == 3 and array.shape[2] in (1, 3, 4):
        array = _to_gray(array, path, bgr=bgr) if array.shape[2] != 1 else array[:, :, 0]
    elif array.ndim != 2:
        msg = f"Image {path} has shape {array.shape}; a 2-D grayscale image is needed."
        raise InputFileError(msg)
    bit_depth: int | None
    if source_dtype == np.uint8:
        bit_depth = 8
    elif source_dtype == np.uint16:
        bit_depth = 16
    elif np.issubdtype(source_dtype, np.floating):
        bit_depth = None
    elif source_dtype == np.bool_:
        bit_depth = 8
        array = array.astype(np.uint8) * 255
    else:
        msg = f"Image {path} has pixel type {source_dtype}; 8-bit, 16-bit or float is needed."
        raise InputFileError(msg)
    data = np.ascontiguousarray(array, dtype=np.float32)
    check_image_array(data, f"image {path}", min_side=3, error=InputFileError)
    return data, bit_depth


def read_image(path: str | os.PathLike) -> Image:
    """Read a grayscale image as float32.

    Parameters
    ----------
    path : path-like
        A TIFF, PNG, BMP or JPEG file.

    Returns
    -------
    Image
        The grey levels as float32 with the file's bit depth and checksum.

    Raises
    ------
    InputFileError
        If the file is missing, unreadable or corrupt, is not a 2-D image, has an
        unsupported pixel type, or holds non-finite values.
    """
    path = check_input_file(path)
    import cv2  # after the path check: a missing file costs no OpenCV import

    is_bgr = False
    try:
        if path.suffix.lower() in _TIFF_SUFFIXES:
            import tifffile

            try:
                with tifffile.TiffFile(path) as tif:
                    array = _read_tiff_page(tif, path)
            except InputFileError:
                raise
            except ValueError as tiff_error:
                # a compression that tifffile decodes only with the optional imagecodecs package
                # (LZW, JPEG, ...): OpenCV's own TIFF decoder reads those
                if "imagecodecs" not in str(tiff_error):
                    raise
                array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                is_bgr = True
                if array is None:
                    raise tiff_error from None
        else:
            _check_header_size(path)
            array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            is_bgr = True
            if array is None:
                raise ValueError("OpenCV could not decode it")
    except InputFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - any decoder failure is a corrupt file to the user
        msg = f"Image {path} cannot be read as an image ({type(exc).__name__}: {exc})."
        raise InputFileError(msg) from None
    data, bit_depth = gray_levels(array, path, bgr=is_bgr)
    return Image(data=data, bit_depth=bit_depth, path=str(path), sha256=sha256_file(path))


def quantise(data: np.ndarray, bit_depth: int) -> np.ndarray:
    """Round and clip grey levels to an unsigned integer image of ``bit_depth`` bits."""
    if bit_depth == 8:
        dtype, top = np.uint8, 255
    elif bit_depth == 16:
        dtype, top = np.uint16, 65535
    else:
        msg = f"Bit depth must be 8 or 16, not {bit_depth}."
        raise ParameterError(msg)
    return np.clip(np.rint(data), 0, top).astype(dtype)


def write_tiff(path: str | os.PathLike, data: np.ndarray, *, description: str | None = None) -> None:
    """Write a 2-D uint8/uint16 array as an uncompressed grayscale TIFF (byte-reproducible)."""
    import tifffile

    if data.dtype not in (np.uint8, np.uint16) or data.ndim != 2:
        msg = f"write_tiff needs a 2-D uint8 or uint16 array, not {data.dtype} {data.shape}."
        raise ParameterError(msg)
    tifffile.imwrite(path, data, photometric="minisblack", description=description,
                     metadata=None, software=None, datetime=None)
