"""Sequences, pairs and batches on a Dask cluster (dicpipe.cluster, --scheduler, dicpipe batch).

One LocalCluster of 2 worker processes serves the module. The fields on the cluster must be
identical, bit for bit, to a serial run: frames are independent pairs (none seeded by its
predecessor, and these small motions never need the seed), and a pair split into chunks gives
the IC-GN result of each point, which does not depend on the other points of the call.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from dicpipe.cluster import ChunkRefiner, PathLoader, connect, correlate_frames  # noqa: E402
from dicpipe.correlate.pipeline import CorrelateOptions, correlate_pair  # noqa: E402
from dicpipe.correlate.sequence import correlate_sequence  # noqa: E402
from dicpipe.io.fieldfiles import load_result  # noqa: E402
from dicpipe.io.images import read_image  # noqa: E402
from tests._cli import invoke, one_sentence  # noqa: E402
from tests.integration.test_cli_correlate import blob_image, write16  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SHAPE = (200, 200)
OPTIONS = ["--subset-size", "21", "--step", "5"]
ARRAYS = ("x", "y", "u", "v", "valid", "status", "zncc", "iterations")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=40) as local:
        yield local


@pytest.fixture(scope="module")
def client(cluster):
    with distributed.Client(cluster) as connected:
        yield connected


def _write_frames(folder: Path, count: int) -> tuple[Path, list[Path]]:
    folder.mkdir(parents=True, exist_ok=True)
    reference = write16(folder / "ref.tif", blob_image(SHAPE, seed=3))
    # a steady motion of (0.4, -0.3) px per frame: 2.4 px at the 6th, inside the search radius
    frames = [write16(folder / f"f{k}.tif", blob_image(SHAPE, shift=(0.4 * k, -0.3 * k), seed=3))
              for k in range(1, count + 1)]
    return reference, frames


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return _write_frames(tmp_path_factory.mktemp("frames"), 6)


def assert_identical(a, b) -> None:
    for name in ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert (a.gradients is None) == (b.gradients is None)
    for name in a.gradients or {}:
        assert np.array_equal(a.gradients[name], b.gradients[name], equal_nan=True), name


def assert_same_folders(one: Path, two: Path, names) -> None:
    for name in names:
        assert_identical(load_result(one / f"{name}.npz"), load_result(two / f"{name}.npz"))


@pytest.mark.parametrize("mode", ["fixed", "incremental", "every:2"])
def test_sequence_on_the_cluster_is_identical_to_serial(frames, cluster, tmp_path, mode):
    reference, images = frames
    serial = invoke("correlate", reference, *images, "-o", tmp_path / "serial", *OPTIONS, "--reference-mode", mode,
                    "--quiet")
    assert serial.exit_code == 0, serial.output
    res = invoke("correlate", reference, *images, "-o", tmp_path / "cluster", *OPTIONS, "--reference-mode", mode,
                 "--scheduler", cluster.scheduler_address, "--quiet")
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines() == [str(tmp_path / "cluster" / f"{p.stem}.npz") for p in images] + [
        str(tmp_path / "cluster" / "sequence.json")]
    assert_same_folders(tmp_path / "serial", tmp_path / "cluster", [p.stem for p in images])
    summary = json.loads((tmp_path / "cluster" / "sequence.json").read_text())
    assert summary["complete"] and summary["n_done"] == 6 and summary["n_failed"] == 0
    assert summary["scheduler"] == cluster.scheduler_address
    last = load_result(tmp_path / "cluster" / "f6.npz")
    if mode == "incremental":  # the points of each pair went to the workers in chunks
        assert last.meta["cluster"]["chunks_so_far"] >= 6 * 2
    if mode == "every:2":
        assert last.meta["sequence"]["reference"] == 3  # f4, the refreshed reference of f5 and f6


def test_one_pair_split_into_chunks_is_identical(frames, client):
    reference_path, images = frames
    reference, deformed = read_image(reference_path).data, read_image(images[3]).data
    options = CorrelateOptions(subset_size=21, step=5)
    serial = correlate_pair(reference, deformed, options)
    refiner = ChunkRefiner(client, points_per_chunk=150)
    chunked = correlate_pair(reference, deformed, options, refiner=refiner)
    assert refiner.chunks_done >= 1296 // 150  # the first refinement alone: 1296 points
    assert_identical(serial, chunked)


def test_pair_from_the_command_line_in_chunks(frames, cluster, tmp_path):
    reference, images = frames
    serial = invoke("correlate", reference, images[2], "-o", tmp_path / "serial.npz", *OPTIONS, "--quiet")
    res = invoke("correlate", reference, images[2], "-o", tmp_path / "cluster.npz", *OPTIONS, "--scheduler",
                 cluster.scheduler_address)
    assert serial.exit_code == 0 and res.exit_code == 0, res.output
    assert res.stderr.startswith("Dask dashboard: ")
    on_cluster = load_result(tmp_path / "cluster.npz")
    assert on_cluster.meta["cluster"]["chunks"] > 0
    assert_identical(load_result(tmp_path / "serial.npz"), on_cluster)


def test_an_interrupted_run_resumes_to_the_same_result(cluster, tmp_path):
    reference, images = _write_frames(tmp_path / "frames", 12)
    serial = invoke("correlate", reference, *images, "-o", tmp_path / "serial", *OPTIONS, "--quiet")
    assert serial.exit_code == 0, serial.output
    out = tmp_path / "cluster"
    command = [sys.executable, "-m", "dicpipe.cli.main", "correlate", str(reference), *map(str, images), "-o",
               str(out), *OPTIONS, "--scheduler", cluster.scheduler_address, "--quiet"]
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=_default_interrupt)
    while not (out / "f2.npz").exists():  # no time limit: the command's own end stops the wait
        if process.poll() is not None:
            pytest.fail(f"the command ended (status {process.returncode}) before the signal: "
                        f"{process.communicate()[1]}")
        time.sleep(0.02)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate()
    assert process.returncode == 130, stderr
    assert stderr.startswith("Error: Interrupted after writing") and "no file is half-written" in stderr
    summary = json.loads((out / "sequence.json").read_text())
    assert not summary["complete"] and 2 <= summary["n_done"] < 12
    written = sorted(p.name for p in out.iterdir())
    # only complete files: the frames sequence.json lists, each loadable, nothing else
    assert written == sorted([Path(row["file"]).name for row in summary["images"]] + ["sequence.json"])
    for row in summary["images"]:
        load_result(row["file"])
    res = invoke("correlate", reference, *images, "-o", out, *OPTIONS, "--scheduler", cluster.scheduler_address,
                 "--resume")
    assert res.exit_code == 0, res.output
    assert f"resume: {summary['n_done']} of 12 results are complete and kept" in res.stderr
    summary = json.loads((out / "sequence.json").read_text())
    assert summary["complete"] and summary["n_done"] == 12 and summary["n_resumed"] >= 2
    assert_same_folders(tmp_path / "serial", out, [p.stem for p in images])


def test_a_signal_while_the_running_summary_is_written_still_lists_the_frame(cluster, tmp_path, monkeypatch):
    """SIGINT just after a frame's file is renamed, while sequence.json is being replaced.

    The summary is written with signals held back, and the interrupt that arrives meanwhile
    still finds the frame listed; before, the signal cut the summary write and the frame
    whose file was on disk was missing from sequence.json (seen once in CI).
    """
    from dicpipe.cli import _cluster

    reference, images = _write_frames(tmp_path / "frames", 3)
    out = tmp_path / "cluster"
    replace_text = _cluster._replace_text

    def signal_then_replace(path, text):
        if any(out.glob("f*.npz")):
            signal.raise_signal(signal.SIGINT)
        replace_text(path, text)

    monkeypatch.setattr(_cluster, "_replace_text", signal_then_replace)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        res = invoke("correlate", reference, *images, "-o", out, *OPTIONS, "--scheduler",
                     cluster.scheduler_address, "--quiet")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert res.exit_code == 130, res.output
    summary = json.loads((out / "sequence.json").read_text())
    written = sorted(p.name for p in out.glob("f*.npz"))
    assert written and sorted(Path(row["file"]).name for row in summary["images"]) == written
    assert summary["n_done"] == len(written) and not summary["complete"]


def test_ctrl_c_on_a_local_cluster_is_one_sentence(tmp_path):
    """Ctrl-C reaches the whole process group, the local cluster's workers too: no worker prints a traceback."""
    reference, images = _write_frames(tmp_path / "frames", 12)  # 11 frames still to go at the signal
    out = tmp_path / "out"
    command = [sys.executable, "-m", "dicpipe.cli.main", "correlate", str(reference), *map(str, images), "-o",
               str(out), *OPTIONS, "--scheduler", "local", "--jobs", "2", "--quiet"]
    # a session of its own: the signal below goes to the command's process group, not to pytest's
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True, preexec_fn=_default_interrupt)
    while not (out / "f1.npz").exists():  # no time limit: the command's own end stops the wait
        if process.poll() is not None:
            pytest.fail(f"the command ended (status {process.returncode}) before the signal: "
                        f"{process.communicate()[1]}")
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGINT)  # as a terminal sends Ctrl-C
    _, stderr = process.communicate()
    assert process.returncode == 130, stderr
    assert stderr.startswith("Error: Interrupted after writing ") and stderr.count("\n") == 1, stderr
    assert "Traceback" not in stderr and "no file is half-written" in stderr


def test_a_signal_while_the_local_cluster_starts_closes_it(frames, tmp_path, monkeypatch):
    """SIGINT after the local cluster is made but before the command holds it: the cluster is closed all the same.

    Before, the interrupt left a cluster that nothing closed but dask's exit hook, which met it
    half-made and printed a traceback after the command's sentence.
    """
    reference, images = frames
    made = []

    class InterruptedWhileMade(distributed.LocalCluster):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)
            signal.raise_signal(signal.SIGINT)  # as Ctrl-C while LocalCluster(...) returns

    monkeypatch.setattr(distributed, "LocalCluster", InterruptedWhileMade)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        res = invoke("correlate", reference, *images, "-o", tmp_path / "out", *OPTIONS, "--scheduler", "local",
                     "--jobs", "1", "--quiet")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert res.exit_code == 130 and res.output == "Error: Interrupted; no output was written.\n", res.output
    assert len(made) == 1 and made[0].status.name == "closed"
    assert not (tmp_path / "out").exists()


def _default_interrupt() -> None:
    # a pytest started with SIGINT ignored (`pytest &` in a script) would pass the ignore on
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_a_scheduler_that_does_not_answer_gives_one_sentence(frames, tmp_path):
    reference, images = frames
    address = f"tcp://127.0.0.1:{_closed_port()}"
    res = invoke("correlate", reference, *images, "-o", tmp_path / "out", "--scheduler", address)
    one_sentence(res, f"No Dask scheduler answers at {address}", "dask scheduler")
    assert not (tmp_path / "out").exists()
    one_sentence(invoke("correlate", reference, *images, "-o", tmp_path / "out", "--scheduler", "somewhere"),
                 "--scheduler must be local", "or tcp://HOST:PORT", "'somewhere'")
    with pytest.raises(Exception, match="No Dask scheduler answers"):
        with connect(address):
            pass


def test_batch_runs_the_same_rows_serially_and_on_a_local_cluster(frames, tmp_path):
    reference, images = frames
    missing = tmp_path / "missing.tif"
    for name in ("serial", "cluster"):
        cases = tmp_path / f"{name}.txt"
        rows = [f"# {name}"] + [f"dicpipe correlate {reference} {image} -o '{tmp_path / name / image.stem}.npz' "
                                f"{' '.join(OPTIONS)} --quiet" for image in images[:1]]
        cases.write_text("\n".join(rows) + f"\n\ncorrelate {reference} {missing} -o x.npz\n")
        extra = [] if name == "serial" else ["--scheduler", "local", "--jobs", "2"]
        res = invoke("batch", cases, *extra, "--quiet")
        assert res.exit_code == 2
        assert res.stdout.splitlines() == [f"{tmp_path / name / images[0].stem}.npz"]
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert lines == [f"{cases}:4: Image {missing} does not exist.",
                         f"Error: 1 of 2 command lines failed ({cases}:4); the others ran."]
    assert_same_folders(tmp_path / "serial", tmp_path / "cluster", [images[0].stem])
    bad = tmp_path / "bad.txt"
    bad.write_text("dicpipe demo -o x\n")
    one_sentence(invoke("batch", bad), f"{bad}, line 1: 'demo' is not a dicpipe command to run in a batch")


def test_a_worker_killed_during_a_run_changes_nothing(frames, client):
    reference_path, images = frames
    reference = read_image(reference_path).data
    options = CorrelateOptions(subset_size=21, step=5)
    serial = correlate_sequence(reference, [PathLoader(str(p)) for p in images], options, reference_mode="every:3")
    client.wait_for_workers(2)
    pids = client.run(os.getpid)
    killed = []

    def kill_a_worker(result) -> None:
        # killed while the frames after the first are still running or waiting
        if not killed:
            pid = next(iter(pids.values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    results = correlate_frames(client, str(reference_path), reference, [str(p) for p in images], options,
                               reference_mode="every:3", on_result=kill_a_worker)
    assert killed and [r.error for r in results] == [None] * 6
    for a, b in zip(serial, results):
        assert_identical(a.field, b.field)
    client.wait_for_workers(2)
    assert killed[0] not in client.run(os.getpid).values()  # the nanny started a new worker


@pytest.mark.slow
def test_the_paper_study_on_a_cluster_gives_the_same_table(tmp_path):
    import csv
    import shutil

    if shutil.which("sh") is None:
        pytest.skip("needs a POSIX sh")
    env = dict(os.environ)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env.pop("DICPIPE", None)
    tables = {}
    for name, extra in (("serial", []), ("cluster", ["--scheduler", "local", "--jobs", "2"])):
        outcome = subprocess.run(["sh", str(REPO / "examples" / "paper_study.sh"), "--quick", "--no-figures",
                                  "--variants", "basic extended", "--work", str(tmp_path / name), *extra],
                                 capture_output=True, text=True, env=env, cwd=REPO, check=False)
        assert outcome.returncode == 0, outcome.stderr[-3000:]
        with open(tmp_path / name / "study.csv", newline="", encoding="utf-8") as handle:
            tables[name] = list(csv.DictReader(handle))
    assert (tmp_path / "cluster" / "batch-score.txt").read_text().count("\n") == 4  # 2 variants x 2 subsets
    assert len(tables["serial"]) == len(tables["cluster"]) == 4
    for serial, cluster in zip(tables["serial"], tables["cluster"]):
        assert serial.keys() == cluster.keys()
        timing = {key for key in serial if key.startswith("cost.") and "second" in key}
        assert {k: v for k, v in serial.items() if k not in timing} == {k: v for k, v in cluster.items()
                                                                         if k not in timing}
