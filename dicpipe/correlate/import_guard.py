"""Refuse the import of one module in one thread, for the duration of a block.

numba's NumPy support imports ``scipy.linalg`` when SciPy is installed, which the refinement's
kernels never use (:mod:`dicpipe.correlate.icgn_kernels`); the kernels' module imports numba
inside :func:`refused_in_this_thread` so that this import is skipped. The refusal holds in the
importing thread only: the kernels are often imported by the background kernel loader
(:mod:`dicpipe.correlate.kernel_loader`) while the caller's own thread goes on, and a
program that imports ``scipy.linalg`` (or ``scipy.optimize``, which needs it) meanwhile gets
it as usual. Hiding the module in ``sys.modules``, as before, made that import fail in every
thread. A module already imported is not refused (it is found in ``sys.modules`` first).

The finder stays in ``sys.meta_path`` once installed: removing an entry while another thread
walks the list could make that thread skip the next finder.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from importlib.abc import MetaPathFinder
from typing import Iterator


class _ThreadRefusals(MetaPathFinder):
    """A meta path finder that refuses the names registered for the calling thread."""

    def __init__(self) -> None:
        self.names: dict[int, set[str]] = {}

    def find_spec(self, fullname, path=None, target=None):
        if fullname in self.names.get(threading.get_ident(), ()):
            raise ModuleNotFoundError(f"No module named {fullname!r} (refused in this thread on purpose)",
                                      name=fullname)
        return None


_REFUSALS = _ThreadRefusals()
_INSTALL = threading.Lock()


@contextlib.contextmanager
def refused_in_this_thread(name: str) -> Iterator[None]:
    """Inside the block, ``import name`` (and its submodules) raises ``ModuleNotFoundError`` in this thread.

    Examples
    --------
    >>> import sys
    >>> with refused_in_this_thread("tabnanny"):
    ...     try:
    ...         import tabnanny
    ...     except ImportError:
    ...         print("refused")
    refused
    >>> import tabnanny  # after the block, as usual
    >>> "tabnanny" in sys.modules
    True
    """
    with _INSTALL:
        if _REFUSALS not in sys.meta_path:
            sys.meta_path.insert(0, _REFUSALS)
    ident = threading.get_ident()
    names = _REFUSALS.names.setdefault(ident, set())
    added = name not in names
    names.add(name)
    try:
        yield
    finally:
        if added:
            names.discard(name)
        if not names:
            _REFUSALS.names.pop(ident, None)
