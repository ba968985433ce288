"""Frames of a video file (.avi, .mp4, ...), read one at a time through ``cv2.VideoCapture``.

A clip is never loaded whole: :func:`read_video_frame` decodes the one frame asked for.
The process keeps one capture open, so a sequence read in order decodes each frame once
(the next frame is simply read); a frame out of order is reached by seeking
(``CAP_PROP_POS_FRAMES``, OpenCV's FFmpeg backend, which decodes forward from the key
frame before it) when it lies more than :data:`GRAB_AHEAD` frames ahead or behind.
Lossless intra-frame codecs (FFV1, HuffYUV, uncompressed) keep the grey levels exactly;
lossy codecs (MJPG, MPEG-4, H.264) change them, which adds to the measurement's noise.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dicpipe.errors import InputFileError

VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".wmv", ".mpg", ".mpeg")

# A frame at most this far ahead of the open capture's position is reached by decoding
# forward (grab), not by seeking.
GRAB_AHEAD = 16

_open_capture: dict = {}  # {"path": str, "capture": cv2.VideoCapture, "position": int}


def is_video(path: str | os.PathLike) -> bool:
    """Whether ``path`` is named as a video file (by its suffix)."""
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def _capture(path: Path):
    import cv2  # deferred: a usage error and --help load no OpenCV

    # FFmpeg's own log lines (a damaged frame) would break the one-sentence rule: a failure
    # reaches the user as this module's sentence instead (AV_LOG_QUIET, read at the first open)
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        msg = f"Video {path} cannot be opened by OpenCV's video reader (an unknown codec or a damaged file)."
        raise InputFileError(msg)
    return capture


def video_frame_count(path: str | os.PathLike) -> int:
    """The number of frames of a video: the container's count, else the frames decoded to its end.

    Raises
    ------
    InputFileError
        If OpenCV cannot open the file or finds no frame in it.
    """
    import cv2

    path = Path(path)
    capture = _capture(path)
    try:
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0:  # a container without a frame count: decode to the end
            count = 0
            while capture.grab():
                count += 1
    finally:
        capture.release()
    if count <= 0:
        msg = f"Video {path} holds no frame that OpenCV can decode."
        raise InputFileError(msg)
    return count


def close_video() -> None:
    """Release the capture this process keeps open (if any)."""
    capture = _open_capture.pop("capture", None)
    _open_capture.clear()
    if capture is not None:
        capture.release()


def _positioned_capture(path: Path, index: int):
    """The open capture of ``path`` with ``index`` as its next frame."""
    import cv2

    if _open_capture.get("path") != str(path):
        close_video()
        _open_capture.update(path=str(path), capture=_capture(path), position=0)
    capture = _open_capture["capture"]
    position = _open_capture["position"]
    if position <= index <= position + GRAB_AHEAD:
        while position < index:
            if not capture.grab():
                break
            position += 1
    else:
        capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        position = int(capture.get(cv2.CAP_PROP_POS_FRAMES))
    _open_capture["position"] = position
    return capture, position


def read_video_frame(path: str | os.PathLike, index: int) -> np.ndarray:
    """Decode frame ``index`` (0 = the first) of a video: the array OpenCV gives (BGR, 8-bit).

    Raises
    ------
    InputFileError
        ``"frame N of PATH cannot be decoded ..."`` when OpenCV returns no image for it (a damaged
        frame, or beyond the real end of a clip whose container count is wrong).
    """
    path = Path(path)
    capture, position = _positioned_capture(path, index)
    ok, frame = capture.read() if position == index else (False, None)
    if not ok or frame is None:
        close_video()  # the capture's position is unknown after a failed read
        msg = f"frame {index} of {path} cannot be decoded (OpenCV's video reader returned no image for it)"
        raise InputFileError(msg)
    _open_capture["position"] = index + 1
    return frame
