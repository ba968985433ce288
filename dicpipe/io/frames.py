"""The inputs of ``dicpipe correlate`` as frames: image files, pages of TIFF stacks, frames of videos.

A :class:`Frame` names one image of a sequence and reads it when called (so a sequence
of a long clip or a big stack holds one frame in memory at a time, and a frame can be
sent to a worker process). It says how the outputs name it (``stem``: the file's stem,
or ``<stem>_<index>`` for a frame of a container), how messages and ``sequence.json`` name
it (``str(frame)``: the path, or ``path#N``), what ``meta["inputs"]`` records (the file's
checksum, plus ``frame`` for a frame of a container) and its content identity for
``--resume`` (:meth:`Frame.identity`: the file's SHA-256 for an image file, the SHA-256
of ``"<file sha256>#<index>"`` for a frame of a container).

:func:`expand_inputs` turns correlate's arguments into frames: a video (``.avi``,
``.mp4``, ... :mod:`dicpipe.io.video`) or a multi-page TIFF given as the only input is
the whole sequence, frame ``reference_index`` (default 0) its reference and the frames
after it the deformed images; a video or stack among the deformed images stands for all
its frames. Frames are converted to gray exactly as still images are
(:func:`dicpipe.io.images.gray_levels`).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

from dicpipe.errors import InputFileError, ParameterError
from dicpipe.io.images import Image, gray_levels, sha256_file
from dicpipe.io.inputs import check_input_file
from dicpipe.io.video import is_video, read_video_frame, video_frame_count

_TIFF_SUFFIXES = (".tif", ".tiff")

_file_checksums: dict[tuple[str, int, int], str] = {}
_colour_warned: set[str] = set()


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, computed once per process for a file that has not changed."""
    stat = os.stat(path)
    key = (str(Path(path).resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _file_checksums:
        _file_checksums[key] = sha256_file(path)
    return _file_checksums[key]


def tiff_page_count(path: str | os.PathLike) -> int:
    """The number of full-resolution pages of a TIFF (reduced-resolution thumbnails not counted)."""
    import tifffile  # deferred: a usage error and --help load no tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            pages = tif.pages
            return sum(1 for k in range(len(pages)) if not getattr(pages[k], "is_reduced", False))
    except Exception as exc:  # noqa: BLE001 - any parser failure is a damaged file to the user
        msg = f"Image {path} cannot be read as a TIFF ({type(exc).__name__}: {exc})."
        raise InputFileError(msg) from None


def _read_tiff_page(path: Path, index: int):
    import tifffile

    with tifffile.TiffFile(path) as tif:
        pages = tif.pages
        full = [k for k in range(len(pages)) if not getattr(pages[k], "is_reduced", False)]
        if index >= len(full):
            msg = f"frame {index} of {path} is missing (the stack holds {len(full)} pages)"
            raise InputFileError(msg)
        return pages[full[index]].asarray()


@dataclass(frozen=True)
class Frame:
    """One image of a sequence: an image file, or frame ``index`` of a video or TIFF stack.

    Attributes
    ----------
    path : Path
        The file.
    index : int or None
        The frame's position in its container (0 = first); None for an image file.
    kind : str
        ``"image"``, ``"video"`` or ``"stack"``.
    digits : int
        Width of the zero-padded index in :attr:`stem`.
    """

    path: Path
    index: int | None = None
    kind: str = "image"
    digits: int = 1

    def __str__(self) -> str:
        return str(self.path) if self.index is None else f"{self.path}#{self.index}"

    @property
    def stem(self) -> str:
        """The name of its result file without ``.npz``."""
        return self.path.stem if self.index is None else f"{self.path.stem}_{self.index:0{self.digits}d}"

    def identity(self) -> str:
        """The content hash that names this frame in a resume key."""
        digest = file_sha256(self.path)
        if self.index is None:
            return digest
        return hashlib.sha256(f"{digest}#{self.index}".encode("ascii")).hexdigest()

    def record(self) -> dict:
        """What ``meta["inputs"]`` holds about it: path, the file's SHA-256 and, in a container, the frame."""
        entry = {"path": str(self.path), "sha256": file_sha256(self.path)}
        if self.index is not None:
            entry["frame"] = self.index
        return entry

    def read(self) -> Image:
        """The frame as an :class:`~dicpipe.io.images.Image` (``path`` is ``str(self)``, the file's checksum).

        Raises
        ------
        InputFileError
            ``"frame N of PATH cannot be decoded ..."`` (or the image file's own message) when it cannot
            be read.
        """
        if self.index is None:
            from dicpipe.io.images import read_image

            return read_image(self.path)
        try:
            if self.kind == "video":
                array, bgr = read_video_frame(self.path, self.index), True
            else:
                array, bgr = _read_tiff_page(self.path, self.index), False
        except InputFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - a decoder failure is a damaged frame to the user
            msg = f"frame {self.index} of {self.path} cannot be decoded ({type(exc).__name__}: {exc})"
            raise InputFileError(msg) from None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            data, bit_depth = gray_levels(array, str(self), bgr=bgr)
        if caught and str(self.path) not in _colour_warned:  # one colour warning per file, not per frame
            _colour_warned.add(str(self.path))
            warnings.warn(f"{self.path}: colour frames converted to gray (BT.601 weights).", stacklevel=2)
        return Image(data=data, bit_depth=bit_depth, path=str(self), sha256=file_sha256(self.path))

    def __call__(self):
        """The grey levels (a sequence's frame loader, :data:`dicpipe.correlate.sequence.FrameLoader`)."""
        return self.read().data


def container_frames(path: str | os.PathLike) -> list[Frame] | None:
    """All frames of a video or multi-page TIFF; None for a file that holds one image.

    Raises
    ------
    InputFileError
        If the video cannot be opened or holds no frame (a damaged TIFF is one image: its
        frame fails when it is read, as any damaged image does).
    """
    path = Path(path)
    if is_video(path):
        count, kind = video_frame_count(path), "video"
    elif path.suffix.lower() in _TIFF_SUFFIXES:
        try:
            count, kind = tiff_page_count(path), "stack"
        except InputFileError:  # a damaged TIFF is one image that fails when its turn comes
            return None
        if count <= 1:
            return None
    else:
        return None
    digits = len(str(count - 1))
    return [Frame(path, index, kind, digits) for index in range(count)]


def expand_inputs(reference: Path, deformed: list[Path], *, reference_index: int | None = None
                  ) -> tuple[Frame, list[Frame], bool]:
    """Correlate's reference and deformed arguments as frames.

    Parameters
    ----------
    reference : Path
        An image file, or a video or multi-page TIFF given as the only input.
    deformed : list of Path
        The deformed images (glob patterns already expanded); videos and stacks among them
        stand for all their frames. Empty when ``reference`` is a video or stack.
    reference_index : int, optional
        With a video or stack as the only input: the frame that is the reference (default 0);
        the frames after it are the deformed images.

    Returns
    -------
    reference : Frame
    deformed : list of Frame
    from_container : bool
        Whether any frame comes from a video or stack (the outputs are then a sequence folder).

    Raises
    ------
    ParameterError
        For a ``reference_index`` outside the clip or without one, a container given with
        other inputs, or no deformed image at all.
    """
    frames = container_frames(check_input_file(reference))
    if frames is not None:
        return _split_container(reference, frames, deformed, reference_index)
    if reference_index is not None:
        msg = (f"--reference picks the reference frame of a video or multi-page TIFF given as the only input; "
               f"here the reference is the image {reference}.")
        raise ParameterError(msg)
    if not deformed:
        msg = (f"Give the deformed image(s) after the reference {reference}, or a video or multi-page TIFF as "
               f"the only input.")
        raise ParameterError(msg)
    expanded: list[Frame] = []
    from_container = False
    for path in deformed:
        inner = container_frames(check_input_file(path)) if Path(path).exists() else None
        if inner is None:
            expanded.append(Frame(Path(path)))
        else:
            expanded.extend(inner)
            from_container = True
    return Frame(Path(reference)), expanded, from_container


def _split_container(path: Path, frames: list[Frame], deformed: list[Path], reference_index: int | None
                     ) -> tuple[Frame, list[Frame], bool]:
    what = "video" if frames[0].kind == "video" else "multi-page TIFF"
    if deformed:
        msg = (f"{path} is a {what}, so it is the whole sequence; give it alone (its first frame, or --reference N, "
               f"is the reference), not with {deformed[0]}.")
        raise ParameterError(msg)
    index = 0 if reference_index is None else int(reference_index)
    if not 0 <= index < len(frames):
        msg = f"--reference {index} is not a frame of {path}, which holds frames 0 to {len(frames) - 1}."
        raise ParameterError(msg)
    if index == len(frames) - 1:
        msg = (f"--reference {index} is the last frame of {path}; the frames after the reference are measured, "
               f"so pick an earlier one.")
        raise ParameterError(msg)
    return frames[index], frames[index + 1:], True
