"""What the CLI tests of bad input share: run a command in-process, and check its one-sentence error."""

from __future__ import annotations

from typer.testing import CliRunner

from dicpipe.cli.main import app

runner = CliRunner()


def invoke(*args):
    """Run ``dicpipe ARGS...`` in this process (each argument turned into text)."""
    return runner.invoke(app, [str(a) for a in args])


def one_sentence(res, *fragments, status=2):
    """The command exited with ``status`` after one ``Error:`` line holding every fragment, no traceback."""
    assert res.exit_code == status, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "Traceback" not in res.output, res.output
    for fragment in fragments:
        assert fragment in res.output, res.output
