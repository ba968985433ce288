"""Faults lose nothing: outputs equal to inputs, full disks, SIGINT and SIGTERM.

Every case ends with one sentence on stderr and a non-zero status, the inputs and any
previous output intact, no temporary (``.part``) file and no empty folder left behind.
The disk-full cases run twice: with the low-level write made to fail (``OSError`` errno
28), and, where ``mount`` is allowed (root), through a real, small tmpfs.
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.fields import DisplacementField
from dicpipe.io.fieldfiles import save_result
from tests.conftest import SAMPLE_DATA
from tests._cli import invoke, one_sentence

runner = CliRunner()


def leftovers(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if ".part" in p.name)


def make_result(path: Path, n_rows=40, n_cols=50) -> Path:
    y, x = np.mgrid[0:n_rows, 0:n_cols].astype(float) * 4 + 20
    rng = np.random.default_rng(0)
    shape = x.shape
    grads = {name: rng.normal(0, 1e-4, shape) for name in ("dudx", "dudy", "dvdx", "dvdy")}
    field = DisplacementField(x=x, y=y, u=rng.normal(0.5, 0.01, shape), v=rng.normal(0.25, 0.01, shape),
                              valid=np.ones(shape, bool), status=np.zeros(shape, np.int8), zncc=np.ones(shape),
                              iterations=np.full(shape, 3, np.int16), gradients=grads,
                              meta={"method": "extended", "options": {"subset_size": 21, "step": 4},
                                    "image_shape": [n_rows * 4 + 40, n_cols * 4 + 40]})
    save_result(path, field)
    return path


# --------------------------------------------------------------------------- output equal to an input


def test_an_output_equal_to_an_input_is_refused_even_with_overwrite(tmp_path):
    result = make_result(tmp_path / "r.npz")
    before = result.read_bytes()
    os.link(result, tmp_path / "link.npz")
    table = tmp_path / "runs.csv"
    assert invoke("score", result, "-t", "translation:u=0.5,v=0.25", "--append", table, "-q").exit_code == 0
    truth = SAMPLE_DATA / "truth.json"
    cases = [
        ["strain", result, "-o", result, "--overwrite"],
        ["strain", result, "-o", tmp_path / "link.npz", "--overwrite"],  # the same file by another name
        ["strain", result, "-o", tmp_path / "." / "r.npz", "--overwrite"],
        ["export", result, "-o", result, "--format", "csv", "--overwrite"],
        ["score", result, "-t", "translation:u=0.5,v=0.25", "-o", result, "--overwrite"],
        ["score", result, "-t", "translation:u=0.5,v=0.25", "--append", result],
        ["score", result, "-t", f"table:{table}", "-o", table, "--overwrite"],
        ["plot", tmp_path / "runs.svg", "-o", tmp_path / "runs.svg", "--overwrite"],  # a table named .svg
    ]
    shutil.copy(table, tmp_path / "runs.svg")
    for args in cases:
        one_sentence(invoke(*args), "is the input", "never overwritten")
    assert result.read_bytes() == before
    shutil.copy(truth, tmp_path / "truth.json")
    one_sentence(invoke("score", result, "-t", tmp_path / "truth.json", "-o", tmp_path / "truth.json",
                        "--overwrite"), "is the input")
    reference, deformed = tmp_path / "reference.tif", tmp_path / "deformed.tif"
    shutil.copy(SAMPLE_DATA / "reference.tif", reference)
    shutil.copy(SAMPLE_DATA / "deformed.tif", deformed)
    image_bytes = deformed.read_bytes()
    one_sentence(invoke("correlate", reference, deformed, "-o", deformed, "--overwrite"), "named .npz")
    shutil.copy(result, tmp_path / "mask.npz")
    one_sentence(invoke("correlate", reference, deformed, "--mask", tmp_path / "mask.npz", "-o",
                        tmp_path / "mask.npz", "--overwrite"), "is the input")
    assert deformed.read_bytes() == image_bytes
    assert leftovers(tmp_path) == []


def test_an_output_named_like_a_file_never_becomes_a_folder(tmp_path):
    result = make_result(tmp_path / "r.npz")
    one_sentence(invoke("correlate", SAMPLE_DATA / "reference.tif", SAMPLE_DATA / "deformed.tif",
                        "-o", tmp_path / "res.csv"), "-o is the result file, named .npz")
    one_sentence(invoke("correlate", SAMPLE_DATA / "reference.tif", SAMPLE_DATA / "deformed.tif",
                        SAMPLE_DATA / "deformed.tif", "-o", tmp_path / "res.csv"), "ends in .csv like a file")
    one_sentence(invoke("score", result, "-t", "translation:u=0.5,v=0.25", "--maps", tmp_path / "maps.png"),
                 "--maps", "ends in .png like a file")
    one_sentence(invoke("simulate", "-o", tmp_path / "pair.tif"), "ends in .tif like a file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]


def test_a_rejected_command_removes_the_folders_it_made(tmp_path):
    result = make_result(tmp_path / "r.npz")
    target = tmp_path / "new" / "deeper" / "s.npz"
    one_sentence(invoke("strain", result, "-o", target, "--method", "nonsense"), "nonsense")
    assert not (tmp_path / "new").exists()
    (tmp_path / "kept").mkdir()
    one_sentence(invoke("strain", result, "-o", tmp_path / "kept" / "s.npz", "--method", "nonsense"), "nonsense")
    assert (tmp_path / "kept").is_dir()  # it existed before: not the command's to remove


# --------------------------------------------------------------------------- disk full, monkeypatched


def enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def fail_after_half(writer):
    """A writer that writes part of its output, then finds the disk full."""

    def half(target, *args, **kwargs):
        Path(target).write_bytes(b"half a file")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(target))

    return half


@pytest.mark.parametrize("case", ["npz", "csv", "mat", "vtk", "png", "tiff", "json", "append"])
def test_a_full_disk_in_every_writer_is_one_sentence_and_keeps_the_old_file(tmp_path, monkeypatch, case):
    import builtins

    result = make_result(tmp_path / "r.npz")
    old = b"the previous output"
    output = {"npz": "s.npz", "csv": "e.csv", "mat": "e.mat", "vtk": "e.vtk", "png": "maps/u.png",
              "tiff": "pair/reference.tif", "json": "report.json", "append": "runs.csv"}[case]
    target = tmp_path / output
    target.parent.mkdir(exist_ok=True)
    args = {"npz": ["strain", result, "-o", target],
            "csv": ["export", result, "-o", target], "mat": ["export", result, "-o", target],
            "vtk": ["export", result, "-o", target],
            "png": ["score", result, "-t", "translation:u=0.5,v=0.25", "--maps", target.parent],
            "tiff": ["simulate", "-o", target.parent, "--size", "128"],
            "json": ["score", result, "-t", "translation:u=0.5,v=0.25", "-o", target],
            "append": ["score", result, "-t", "translation:u=0.5,v=0.25", "--append", target]}[case]
    if case == "append":
        assert invoke(*args, "-q").exit_code == 0
        old = target.read_bytes()
    else:
        target.write_bytes(old)
    real_open = builtins.open

    def full_disk_open(file, mode="r", *a, **k):
        handle = real_open(file, mode, *a, **k)
        if any(c in mode for c in "wa+") and Path(str(file)).parent.resolve() == target.parent.resolve():
            real_write = handle.write

            def write(data):
                real_write(data[: len(data) // 2])  # half of it reaches the disk
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            class Full:
                def __getattr__(self, name):
                    return getattr(handle, name)

                def __enter__(self):
                    return self

                def __exit__(self, *exc):
                    handle.close()
                    return False

                def __iter__(self):
                    return iter(handle)

            full = Full()
            full.write = write
            return full
        return handle

    import io

    monkeypatch.setattr(builtins, "open", full_disk_open)
    monkeypatch.setattr(io, "open", full_disk_open)  # pathlib's write_text opens through io.open
    res = invoke(*args, "--overwrite", "-q") if case != "append" else invoke(*args, "-q")
    monkeypatch.undo()
    fragment = "Cannot append to table" if case == "append" else "Cannot write"
    one_sentence(res, fragment, str(target.parent), "No space left on device")
    assert ".part" not in res.output
    assert target.read_bytes() == old
    assert leftovers(tmp_path) == []


def test_atomic_outputs_name_the_output_not_the_temporary_file(tmp_path):
    from dicpipe.errors import OutputError
    from dicpipe.io.atomic import atomic_outputs

    targets = [tmp_path / "a.npz", tmp_path / "b.json"]
    targets[1].write_text("old")
    with pytest.raises(OutputError) as info:
        with atomic_outputs(targets) as (first, second):
            first.write_bytes(b"done")
            second.write_text("half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(second))
    assert str(info.value) == (f"Cannot write output {targets[1]}: No space left on device; "
                               f"the previous file is kept.")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.json"] and targets[1].read_text() == "old"


# --------------------------------------------------------------------------- disk full, a real tmpfs


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs (root only); skipped, saying why, where mount is not allowed."""
    if shutil.which("mount") is None:
        pytest.skip("no mount command on this machine")
    mountpoint = tmp_path / "disk"
    mountpoint.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mountpoint)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip() or done.returncode})")
    try:
        yield mountpoint
    finally:
        subprocess.run(["umount", str(mountpoint)], check=False)


def fill(disk: Path, leave: int = 0) -> None:
    """Fill the disk, leaving about ``leave`` bytes (whole pages)."""
    filler = disk / f"filler-{uuid.uuid4().hex}"
    free = shutil.disk_usage(disk).free - leave
    with open(filler, "wb", buffering=0) as handle:
        try:
            while free > 0:
                free -= handle.write(b"\0" * min(free, 1 << 16))
        except OSError as exc:
            assert exc.errno == errno.ENOSPC


def test_a_real_full_disk_for_each_writer(tmp_path, small_disk):
    result = make_result(tmp_path / "r.npz", n_rows=60, n_cols=60)  # exports of ~0.5 MB
    old = b"the previous output"
    for name in ("s.npz", "e.csv", "e.mat", "e.vtk", "report.json"):
        (small_disk / name).write_bytes(old)
    fill(small_disk)
    cases = {"s.npz": ["strain", result], "e.csv": ["export", result], "e.mat": ["export", result],
             "e.vtk": ["export", result], "report.json": ["score", result, "-t", "translation:u=0.5,v=0.25"]}
    for name, args in cases.items():
        res = invoke(*args, "-o", small_disk / name, "--overwrite", "-q")
        one_sentence(res, f"Cannot write output {small_disk / name}: No space left on device; the previous file is kept")
        assert (small_disk / name).read_bytes() == old
    res = invoke("simulate", "-o", small_disk / "pair", "--size", "256", "-q")
    one_sentence(res, "No space left on device")
    res = invoke("score", result, "-t", "translation:u=0.5,v=0.25", "--maps", small_disk / "maps", "-q")
    one_sentence(res, f"outputs in {small_disk / 'maps'}", "No space left on device", "none of them was changed")
    assert leftovers(small_disk) == []
    assert not (small_disk / "pair").exists() and not (small_disk / "maps").exists()


def test_a_real_full_disk_appends_no_half_row(tmp_path, small_disk):
    result = make_result(tmp_path / "r.npz")
    table = small_disk / "runs.csv"
    score = ["score", result, "-t", "translation:u=0.5,v=0.25", "--append", table, "-q"]
    assert invoke(*score).exit_code == 0
    before = table.read_bytes()
    fill(small_disk)  # the table's last page still has room for part of a row
    one_sentence(invoke(*score), f"Cannot append to table {table}: No space left on device; the table is as it was")
    assert table.read_bytes() == before
    new_table = small_disk / "new.csv"
    one_sentence(invoke(*score[:-2], new_table, "-q"), "No space left on device")
    assert not new_table.exists()


# --------------------------------------------------------------------------- signals


def _default_interrupt() -> None:
    # A shell without job control starts `pytest &` with SIGINT ignored, and children inherit that;
    # the command rightly keeps an inherited ignore, so the child starts as a terminal would start it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(args: list, cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "dicpipe.cli.main", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_interrupt)


def wait_for(condition, process: subprocess.Popen) -> None:
    """Poll until ``condition()`` holds (no time limit: the process's own end stops the wait)."""
    while not condition():
        if process.poll() is not None:
            out, err = process.communicate()
            pytest.fail(f"the command ended (status {process.returncode}) before the signal: {err}")
        time.sleep(0.01)


@pytest.mark.parametrize("signum, status, word", [(signal.SIGINT, 130, "Interrupted"),
                                                  (signal.SIGTERM, 143, "Terminated (SIGTERM)")])
def test_a_signal_mid_run_leaves_no_part_file_and_no_folder_it_made(tmp_path, signum, status, word):
    folder = tmp_path / "pair"
    process = start(["simulate", "-o", folder, "--size", "3000", "--blur-sigma", "1", "-q"], tmp_path)
    wait_for(folder.exists, process)  # made by the output checks, before the rendering
    process.send_signal(signum)
    out, err = process.communicate()
    assert process.returncode == status, err
    assert err.startswith(f"Error: {word}; no output was written.") and "Traceback" not in err, err
    assert not folder.exists() and leftovers(tmp_path) == []


def interrupting_app(body) -> "typer.Typer":
    """A one-command app whose command (under handle_errors) runs ``body()``."""
    import typer

    from dicpipe.cli._common import handle_errors

    one = typer.Typer()
    one.command()(handle_errors(body))
    return one


@pytest.fixture
def interrupt_as_in_a_terminal():
    """Python's own SIGINT handler in force, even when pytest was started with SIGINT ignored."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_an_interrupt_lost_by_a_library_still_stops_the_command_before_it_writes(tmp_path, interrupt_as_in_a_terminal):
    """A library that swallows the KeyboardInterrupt (CPython 3.11's import can) does not make SIGINT lost."""
    from dicpipe.io.atomic import atomic_outputs

    def body():
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            pass  # lost, as in a lazy import of SciPy
        with atomic_outputs([tmp_path / "out.txt"]) as (tmp,):
            tmp.write_text("written after the signal")

    res = runner.invoke(interrupting_app(body), [])
    assert res.exit_code == 130 and res.output == "Error: Interrupted; no output was written.\n", res.output
    assert list(tmp_path.iterdir()) == []
    quiet = runner.invoke(interrupting_app(lambda: signal.raise_signal(signal.SIGINT)), [])
    assert quiet.exit_code == 130, quiet.output
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # given back after the command
    with atomic_outputs([tmp_path / "later.txt"]) as (tmp,):  # the interrupt ended with its command
        tmp.write_text("written by a later call")
    assert (tmp_path / "later.txt").read_text() == "written by a later call"


@pytest.fixture
def another_thread():
    """A second thread, started with SIGINT and SIGTERM unblocked (as OpenBLAS's, numba's or a Dask client's)."""
    import threading

    ready, stop = threading.Event(), threading.Event()

    def wait_with_the_signals_unblocked():
        # also where pytest inherited them blocked: the signal below must have a thread to go to
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
        ready.set()
        stop.wait()

    thread = threading.Thread(target=wait_with_the_signals_unblocked, name="another-thread", daemon=True)
    thread.start()
    ready.wait()
    yield thread
    stop.set()
    thread.join()


def kill_and_wait_for_the_handler(seen: list, signum=signal.SIGINT) -> None:
    """Send ``signum`` to this process (as ``kill`` or Ctrl-C do) and wait until its Python handler has run.

    While the main thread blocks the signal, the kernel gives it to another thread; the handler
    then runs in the main thread all the same. No time limit: the signal reaches this live process.
    """
    os.kill(os.getpid(), signum)
    while not seen:
        time.sleep(0.001)


@pytest.fixture
def handler_calls(monkeypatch):
    """The signals the command line's handlers were called with, in order (the handlers act as usual)."""
    from dicpipe.cli import _common

    calls: list[int] = []
    for name in ("_raise_interrupted", "_raise_terminated"):
        handler = getattr(_common, name)

        def recording(signum, frame, handler=handler):
            calls.append(signum)
            return handler(signum, frame)

        monkeypatch.setattr(_common, name, recording)
    return calls


@pytest.mark.parametrize("signum, status, word", [(signal.SIGINT, 130, "Interrupted"),
                                                  (signal.SIGTERM, 143, "Terminated (SIGTERM)")])
def test_a_signal_taken_by_another_thread_waits_for_the_end_of_a_deferred_block(
        tmp_path, interrupt_as_in_a_terminal, another_thread, handler_calls, signum, status, word):
    """signals_deferred holds a signal back also when the process has other threads (the mask is per thread)."""
    from dicpipe.io.atomic import signals_deferred

    reached: list[str] = []

    def body():
        with signals_deferred():
            kill_and_wait_for_the_handler(handler_calls, signum)
            reached.append("the end of the block")
        reached.append("after the block")

    res = runner.invoke(interrupting_app(body), [])
    assert res.exit_code == status and res.output == f"Error: {word}; no output was written.\n", res.output
    assert handler_calls[0] == signum and reached == ["the end of the block"]


def test_a_signal_taken_by_another_thread_during_a_rename_still_names_the_file(
        tmp_path, monkeypatch, interrupt_as_in_a_terminal, another_thread, handler_calls):
    """SIGINT just after an output's rename, in a process with other threads: the message names the file.

    Before, the handler raised between the rename and its record (signals_deferred blocked the
    signal only in the main thread), and the command said that no output was written while
    the file was complete on disk (in a sequence on a cluster, a frame missing from sequence.json).
    """
    from dicpipe.io.atomic import atomic_outputs

    output = tmp_path / "out.txt"
    rename = os.replace

    def rename_then_signal(source, target):
        rename(source, target)
        if Path(target) == output:
            kill_and_wait_for_the_handler(handler_calls)

    def body():
        with atomic_outputs([output]) as (temporary,):
            temporary.write_text("complete")

    monkeypatch.setattr(os, "replace", rename_then_signal)
    res = runner.invoke(interrupting_app(body), [])
    assert res.exit_code == 130, res.output
    assert res.output == (f"Error: Interrupted after writing 1 complete file(s) ({output}); "
                          f"no file is half-written.\n"), res.output
    assert output.read_text() == "complete" and leftovers(tmp_path) == []


def _run_module(tmp_path, name: str, source: str, *, default_interrupt: bool = True) -> subprocess.CompletedProcess:
    """Write ``source`` as module ``name`` and run it with ``python -m``, as the dicpipe command is run
    (``python -c`` would exit before CPython's check of a pending SIGINT)."""
    (tmp_path / f"{name}.py").write_text(source)
    return subprocess.run([sys.executable, "-m", name], cwd=tmp_path, capture_output=True, text=True,
                          preexec_fn=_default_interrupt if default_interrupt else None)


def test_an_interrupt_raised_through_exec_ends_with_status_130(tmp_path):
    """SIGINT inside ``exec`` of a string (SciPy's import runs ``from numpy import *`` so) still exits 130."""
    done = _run_module(tmp_path, "interrupted_command",
                       "import typer\n"
                       "from dicpipe.cli._common import handle_errors\n"
                       "app = typer.Typer()\n"
                       "app.command()(handle_errors(lambda: exec('import os, signal; os.kill(os.getpid(), signal.SIGINT)')))\n"
                       "app()\n")
    assert done.returncode == 130 and done.stderr == "Error: Interrupted; no output was written.\n", done


def test_ctrl_c_before_the_command_starts_is_one_sentence(tmp_path):
    """SIGINT while the console script still loads the command line (Python's own handler): no traceback."""
    done = _run_module(tmp_path, "early_interrupt",
                       "import signal\n"
                       "import dicpipe.cli.main as cli\n"
                       "cli.app = lambda: signal.raise_signal(signal.SIGINT)  # as if Ctrl-C came while typer built the command\n"
                       "cli.main()\n")
    assert done.returncode == 130 and done.stderr == "Error: Interrupted; no output was written.\n", done
    done = _run_module(tmp_path, "late_termination",
                       "import dicpipe.cli.main as cli\n"
                       "from dicpipe.cli._common import Terminated\n"
                       "def app():\n"
                       "    raise Terminated()  # as a SIGTERM just after the command gave its handlers back\n"
                       "cli.app = app\n"
                       "cli.main()\n", default_interrupt=False)
    assert done.returncode == 143 and done.stderr == "Error: Terminated (SIGTERM); no output was written.\n", done


def test_a_signal_whose_exception_python_cannot_raise_prints_no_traceback(tmp_path):
    """SIGTERM handled inside a ``__del__`` (or an import-lock weakref callback): exit 143, one sentence."""
    (tmp_path / "lost_signal_command.py").write_text(
        "import os, signal\n"
        "import typer\n"
        "from dicpipe.cli._common import handle_errors\n"
        "from dicpipe.io.atomic import atomic_outputs\n"
        "class Dropped:\n"
        "    def __del__(self):\n"
        "        os.kill(os.getpid(), signal.SIGTERM)  # its handler raises here, where Python cannot\n"
        "def body():\n"
        "    Dropped()\n"
        "    with atomic_outputs(['out.txt']) as (tmp,):\n"
        "        tmp.write_text('written after the signal')\n"
        "app = typer.Typer()\n"
        "app.command()(handle_errors(body))\n"
        "app()\n")
    done = subprocess.run([sys.executable, "-m", "lost_signal_command"], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 143 and done.stderr == "Error: Terminated (SIGTERM); no output was written.\n", done
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lost_signal_command.py"]


def test_an_interrupted_sequence_says_what_it_wrote(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(1, 9):
        shutil.copy(SAMPLE_DATA / "deformed.tif", frames / f"f{k}.tif")
    out = tmp_path / "out"
    process = start(["correlate", SAMPLE_DATA / "reference.tif", frames / "f*.tif", "-o", out,
                     "--reference-mode", "incremental", "--step", "4", "-q"], tmp_path)
    # signalled once the first file is listed on stdout, not as soon as it exists: a signal between
    # the rename and the print would leave a complete file that stdout never names
    first_line = process.stdout.readline()  # no time limit: the command's end gives an empty line
    if not first_line:
        _, err = process.communicate()
        pytest.fail(f"the command ended (status {process.returncode}) before the signal: {err}")
    process.send_signal(signal.SIGTERM)
    out_text, err = process.communicate()
    assert process.returncode == 143, err
    assert err.startswith("Error: Terminated (SIGTERM) after writing ") and "no file is half-written" in err, err
    written = sorted(p.name for p in out.iterdir())
    assert "f1.npz" in written and "sequence.json" not in written and leftovers(out) == []
    assert first_line == f"{out / 'f1.npz'}\n" and f"{out / 'f1.npz'}" in err


def test_a_signal_while_a_file_is_being_written_keeps_the_old_file(tmp_path):
    """SIGTERM arrives while the temporary file exists (the writer is at work): the old output stays."""
    result = make_result(tmp_path / "r.npz", n_rows=700, n_cols=700)  # a CSV of some tens of MB
    output = tmp_path / "e.csv"
    output.write_text("the previous export\n")
    process = start(["export", result, "-o", output, "--overwrite", "-q"], tmp_path)
    wait_for(lambda: any(p.name.startswith(".e.csv.") for p in tmp_path.iterdir()), process)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate()
    assert process.returncode == 143, err
    assert err == "Error: Terminated (SIGTERM); no output was written.\n"
    assert output.read_text() == "the previous export\n" and leftovers(tmp_path) == []


def test_concurrent_appends_give_one_header_and_whole_rows(tmp_path):
    from dicpipe.score.table import TABLE_COLUMNS

    result = make_result(tmp_path / "r.npz")
    table = tmp_path / "runs.csv"
    runs = [start(["score", result, "-t", "translation:u=0.5,v=0.25", "--append", table, "--label", f"run{k}",
                   "-q"], tmp_path) for k in range(4)]
    for process in runs:
        _, err = process.communicate()
        assert process.returncode == 0, err
    import csv

    rows = list(csv.reader(table.open(newline="")))
    assert rows[0] == list(TABLE_COLUMNS) and len(rows) == 5
    assert all(len(row) == len(TABLE_COLUMNS) for row in rows)
    labels = sorted(row[TABLE_COLUMNS.index("label")] for row in rows[1:])
    assert labels == [f"run{k}" for k in range(4)]


def test_resume_continues_an_interrupted_fixed_sequence(tmp_path):
    from dicpipe.io.fieldfiles import load_result

    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(1, 13):
        shutil.copy(SAMPLE_DATA / ("deformed.tif" if k % 2 else "reference.tif"), frames / f"f{k}.tif")
    out = tmp_path / "out"
    args = ["correlate", SAMPLE_DATA / "reference.tif", frames / "f*.tif", "-o", out, "--step", "6", "-q"]
    process = start(args, tmp_path)
    wait_for(lambda: (out / "f2.npz").exists(), process)  # then 10 more images to go
    process.send_signal(signal.SIGINT)
    _, err = process.communicate()
    assert process.returncode == 130 and "no file is half-written" in err, err
    kept = {p.name: p.read_bytes() for p in out.glob("*.npz")}
    assert "f1.npz" in kept and not (out / "sequence.json").exists()
    one_sentence(invoke(*args, "--resume", "--step", "7"), "Cannot resume", "other images or options")
    one_sentence(invoke(*args, "--resume", "--reference-mode", "incremental"), "--resume continues only")
    res = invoke(*args, "--resume")
    assert res.exit_code == 0, res.output
    for name, data in kept.items():
        assert (out / name).read_bytes() == data  # kept, not measured again
    import json

    summary = json.loads((out / "sequence.json").read_text())
    assert summary["n_images"] == 12 and summary["n_failed"] == 0 and summary["n_resumed"] == len(kept)
    assert [Path(row["file"]).name for row in summary["images"]] == [f"f{k}.npz" for k in range(1, 13)]
    assert sum(bool(row.get("resumed")) for row in summary["images"]) == len(kept)
    fresh = tmp_path / "fresh"
    assert invoke(*args[:3], "-o", fresh, "--step", "6", "-q").exit_code == 0
    for k in range(1, 13):
        a, b = load_result(out / f"f{k}.npz"), load_result(fresh / f"f{k}.npz")
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.status, b.status)
    again = invoke(*args, "--resume")  # everything complete: only the summary is written again
    assert again.exit_code == 0 and again.stdout.splitlines() == [str(out / "sequence.json")]
