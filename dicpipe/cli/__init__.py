"""The ``dicpipe`` command line: one small module per command over :mod:`._common`."""
