"""Files: images, ground-truth sidecars, result and strain files, atomic writes.

This package is the only place where files are read or written; everything else
takes and returns arrays and small dataclasses.
"""
