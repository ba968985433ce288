"""Fast start: the CLI, every --help and a usage error load no numerical library.

Structural, not timed: each case runs in a fresh interpreter and the test looks at
``sys.modules`` when it ends. NumPy, SciPy, OpenCV, numba, tifffile and matplotlib load
only when a command runs its work (figures before and after: docs/threads.md); and NumPy
not at all before a command starts, so that the thread budget's environment variables
are set before NumPy loads its BLAS (dicpipe/threads.py).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dicpipe.cli.main import COMMANDS

HEAVY = ("cv2", "scipy", "numba", "tifffile", "matplotlib")
# pydantic: typer 0.29 coerces options through it (pyproject.toml pins typer below 0.29)
BEFORE_ANY_COMMAND = (*HEAVY, "numpy", "pydantic")
PYTHON_MARKS = ("``", "<list[", "<tuple[", "<Path", "<path", "<int>", "<float>", "<str>", "<text>", "<integer>",
                "{", "}")

_PROBE = """
import json, sys
report, argv = sys.argv[1], json.loads(sys.argv[2])
code = None
try:
    if argv is None:
        import dicpipe.cli.main
    else:
        sys.argv = ["dicpipe", *argv]
        import dicpipe.cli.main as cli
        cli.end_process = sys.exit  # the modules are reported after the command, not lost with the process
        cli.main()
except SystemExit as exc:
    code = exc.code
with open(report, "w") as handle:
    json.dump({"code": code, "modules": sorted({name.split(".")[0] for name in sys.modules})}, handle)
"""


def _run(tmp_path, argv):
    report = tmp_path / "report.json"
    completed = subprocess.run([sys.executable, "-c", _PROBE, str(report), json.dumps(argv)],
                               capture_output=True, text=True, cwd=tmp_path)
    assert report.is_file(), completed.stderr
    result = json.loads(report.read_text())
    return result["code"], set(result["modules"]), completed


def test_importing_the_cli_loads_no_numerical_library(tmp_path):
    _, modules, _ = _run(tmp_path, None)
    assert not modules & set(BEFORE_ANY_COMMAND), sorted(modules & set(BEFORE_ANY_COMMAND))


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_loads_no_numerical_library(tmp_path, command):
    code, modules, completed = _run(tmp_path, ["--help"] if command is None else [command, "--help"])
    assert code in (0, None), completed.stderr
    assert "Usage" in completed.stdout
    # plain words: no reST marks, no Python types as placeholders (<list[Path]>, <Path,Path>, <int>),
    # no typer braces around the arguments ({reference})
    for mark in PYTHON_MARKS:
        assert mark not in completed.stdout, (mark, completed.stdout)
    assert not modules & set(BEFORE_ANY_COMMAND), sorted(modules & set(BEFORE_ANY_COMMAND))


@pytest.mark.parametrize("argv", [
    ["correlate", "in/a.tif", "in/b.tif", "-o", "out.npz", "--threads", "0"],
    ["correlate", "in/a.tif", "in/b.tif", "-o", "out.npz", "--step", "0"],
    ["correlate", "in/a.tif", "in/b.tif", "-o", "out.npz", "--interpolation", "nearest"],
    ["simulate", "-o", "pair", "--size", "0"],
    ["simulate", "-o", "pair", "--speckle-size", "-1"],
    ["strain", "missing.npz", "-o", "strain.npz"],
    ["score", "missing.npz", "--truth", "none"],
])
def test_a_usage_error_loads_no_heavy_module(tmp_path, argv):
    (tmp_path / "in").mkdir()
    for name in ("a.tif", "b.tif"):  # inputs that exist, so that the option itself is refused
        (tmp_path / "in" / name).write_bytes(b"")
    code, modules, completed = _run(tmp_path, argv)
    assert code == 2, completed.stderr
    message = completed.stderr.strip()
    assert message.startswith("Error:") and "\n" not in message, message
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))
    assert {p.name for p in tmp_path.iterdir()} <= {"report.json", "in"}


@pytest.mark.parametrize("argv", [
    ["correlate", "missing.tif", "b.tif", "-o", "out.npz"],
    ["strain", "missing.npz", "-o", "strain.npz"],
    ["score", "missing.npz", "--truth", "none"],
])
def test_a_missing_input_is_refused_before_numpy_loads(tmp_path, argv):
    code, modules, completed = _run(tmp_path, argv)
    assert code == 2 and completed.stderr.strip().endswith(f"{argv[1]} does not exist."), completed.stderr
    assert "numpy" not in modules


def test_the_console_script_ends_with_its_status_after_the_exit_handlers(tmp_path):
    """main() ends the process by os._exit (no interpreter teardown), after atexit handlers and flushing."""
    script = tmp_path / "ending.py"
    script.write_text(
        "import atexit, sys\n"
        "marker = sys.argv[1]\n"
        "atexit.register(lambda: open(marker, 'w').write('ran'))\n"
        "print('buffered line', end='')  # unflushed: a pipe's buffer, written only by the final flush\n"
        "sys.argv = ['dicpipe', *sys.argv[2:]]\n"
        "from dicpipe.cli.main import main\n"
        "main()\n")
    marker = tmp_path / "marker.txt"
    done = subprocess.run([sys.executable, str(script), str(marker), "--version"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("buffered linedicpipe ") and marker.read_text() == "ran"
    marker.unlink()
    done = subprocess.run([sys.executable, str(script), str(marker), "correlate", "missing.tif", "missing2.tif",
                           "-o", "out.npz"], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.startswith("Error: ") and marker.read_text() == "ran"
