"""Errors that dicpipe reports to a user as one clear sentence.

Library functions raise these for bad input (a wrong option, an unreadable file, a
sidecar that does not fit). The command line catches them, prints the message to
stderr and exits non-zero, without a traceback. Failures at single points of
interest are *not* errors: they are data (NaN values and a status flag).
"""


class DicpipeError(Exception):
    """Base class of every user-facing dicpipe error; ``str(err)`` is one sentence."""


class ParameterError(DicpipeError, ValueError):
    """An option or argument is out of range or inconsistent with the others."""


class InputFileError(DicpipeError):
    """An input file is missing, unreadable, corrupt or of the wrong kind."""


class OutputError(DicpipeError):
    """An output cannot be written (exists without overwrite, unwritable folder)."""


class SidecarError(DicpipeError):
    """A ground-truth sidecar or truth description is malformed or does not fit."""
