"""Markdown tables on stdout, shared by the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations

import sys


def table(title: str, header: list[str], rows: list[list]) -> None:
    """Print ``rows`` under ``header`` as a markdown table headed ``## title``; floats to 4 digits."""
    print(f"\n## {title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row) + " |")
    sys.stdout.flush()
