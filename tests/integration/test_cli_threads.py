"""`--threads N` on the commands that compute, `--jobs` dividing it: limits, validation, same results."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dicpipe.cli.main import app
from dicpipe.threads import THREAD_VARIABLES
from tests.integration.test_cli_correlate import blob_image, write16

SHAPE = (96, 104)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("threads")
    reference = write16(folder / "ref.tif", blob_image(SHAPE, seed=3))
    deformed = write16(folder / "def.tif", blob_image(SHAPE, shift=(0.35, -0.6), seed=3))
    write16(folder / "def2.tif", blob_image(SHAPE, shift=(0.7, -1.2), seed=3))
    return folder, reference, deformed


def invoke(*args):
    return CliRunner().invoke(app, [*map(str, args)])


@pytest.mark.parametrize("method", ["basic", "extended"])
def test_one_and_two_threads_give_the_same_arrays(pair, tmp_path, method):
    _, reference, deformed = pair
    arrays = {}
    for threads in (1, 2):
        output = tmp_path / f"t{threads}.npz"
        result = invoke("correlate", reference, deformed, "-o", output, "--method", method, "--subset-size", "21",
                        "--step", "6", "--threads", threads, "--quiet")
        assert result.exit_code == 0, result.output
        with np.load(output) as data:
            arrays[threads] = {name: data[name] for name in data.files if name != "meta"}
            assert json.loads(str(data["meta"]))["threads"] == threads
    assert arrays[1].keys() == arrays[2].keys() and "u" in arrays[1]
    assert int(arrays[1]["valid"].sum()) > 50
    for name in arrays[1]:
        np.testing.assert_array_equal(arrays[1][name], arrays[2][name], err_msg=name)


@pytest.mark.parametrize("command", ["correlate", "simulate", "strain", "score", "demo"])
@pytest.mark.parametrize("value", ["0", "-2"])
def test_a_bad_thread_count_is_one_sentence(pair, tmp_path, command, value):
    folder, reference, deformed = pair
    output = tmp_path / "out"
    args = {"correlate": [reference, deformed, "-o", output],
            "simulate": ["-o", output],
            "strain": [folder / "missing.npz", "-o", output],
            "score": [folder / "missing.npz", "--truth", "none", "-o", output],
            "demo": ["-o", output]}[command]
    result = invoke(command, *args, "--threads", value)
    assert result.exit_code == 2, result.output
    message = result.stderr.strip()
    assert message == f"Error: --threads must be a whole number >= 1, not {value}.", message
    assert not output.exists()


_PROBE = """
import json, sys
import dicpipe.cli.correlate as cli

report, measure = sys.argv[1], cli._pair

def measure_then_report(*args, **kwargs):
    measure(*args, **kwargs)
    import cv2, numba
    from threadpoolctl import threadpool_info
    state = {"blas": sorted({lib["num_threads"] for lib in threadpool_info()}), "n_blas": len(threadpool_info()),
             "cv2": cv2.getNumThreads(), "numba": numba.get_num_threads()}
    with open(report, "w") as handle:
        json.dump(state, handle)

cli._pair = measure_then_report
sys.argv = ["dicpipe", *sys.argv[2:]]
from dicpipe.cli.main import main
main()
"""


def test_inside_a_command_every_library_runs_on_the_budget(pair, tmp_path):
    # the real console script: NumPy, SciPy, OpenCV load inside the command, after --threads
    pytest.importorskip("numba")
    _, reference, deformed = pair
    report = tmp_path / "state.json"
    environment = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES and k != "NUMBA_NUM_THREADS"}
    completed = subprocess.run([sys.executable, "-c", _PROBE, str(report), "correlate", str(reference), str(deformed),
                                "-o", str(tmp_path / "r.npz"), "--subset-size", "21", "--step", "12", "--threads", "1",
                                "--quiet"], capture_output=True, text=True, env=environment)
    assert completed.returncode == 0, completed.stderr
    state = json.loads(report.read_text())
    assert state["blas"] == [1] and state["n_blas"] >= 2
    assert state["cv2"] == 1 and state["numba"] == 1


def test_a_sequence_records_its_budget(pair, tmp_path):
    folder, reference, deformed = pair
    out = tmp_path / "seq"
    result = invoke("correlate", reference, deformed, folder / "def2.tif", "-o", out, "--subset-size", "21",
                    "--step", "12", "--jobs", "2", "--threads", "2", "--quiet")
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "sequence.json").read_text())
    assert summary["jobs"] == 2 and summary["threads"] == 2 and summary["n_failed"] == 0


def test_the_model_error_correction_gives_the_same_arrays_with_one_and_two_threads(tmp_path):
    # the bundled cantilever pair: --shape-function auto subtracts the affine model error at 1374 points
    # (measured); its fits, noise propagation and subset sums must not depend on the thread budget
    sample = Path(__file__).resolve().parents[2] / "sample_data"
    arrays = {}
    for threads in (1, 2):
        output = tmp_path / f"s{threads}.npz"
        result = invoke("correlate", sample / "reference.tif", sample / "deformed.tif", "-o", output,
                        "--threads", threads, "--quiet")
        assert result.exit_code == 0, result.output
        with np.load(output) as data:
            arrays[threads] = {name: data[name] for name in data.files if name != "meta"}
            corrected = json.loads(str(data["meta"]))["curvature_correction"]["n_corrected"]
    assert corrected > 1000 and np.isfinite(arrays[2]["model_error_u"]).sum() == corrected
    for name in arrays[1]:
        np.testing.assert_array_equal(arrays[1][name], arrays[2][name], err_msg=name)
