"""dicpipe inspect: the report of a simulated pair of known noise, and one-sentence errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dicpipe.io.images import write_tiff
from dicpipe.simulate import simulate_from_options
from tests._cli import invoke, one_sentence


@pytest.fixture
def noisy_pair(tmp_path):
    pair = simulate_from_options(width=300, speckle_size=0.03, speckle_spacing=0.03, blur_sigma=1.0, noise_sigma=3.0,
                         bit_depth=8, field="translation", field_params={"u": 0.3}, seed=4)
    write_tiff(tmp_path / "ref.tif", pair.reference)
    write_tiff(tmp_path / "def.tif", pair.deformed)
    return tmp_path


def test_inspect_writes_the_report_and_prints_the_summary(noisy_pair):
    out = noisy_pair / "report.json"
    res = invoke("inspect", noisy_pair / "ref.tif", noisy_pair / "def.tif", "-o", out, "--target-std", "0.02")
    assert res.exit_code == 0, res.output
    report = json.loads(out.read_text())
    assert report["noise"]["sigma"] == pytest.approx(3.0, rel=0.2)  # measured 3.3
    assert set(report["noise"]["per_image"]) == {"reference", "deformed"}
    assert report["aliasing"]["aliased"] is False and report["aliasing"]["sigma"] == 0.0
    assert report["recommended_subset"]["std_p90"] <= 0.02
    assert report["noise_floor"]["subset_size"] == 31 and report["noise_floor"]["std_median"] > 0
    assert "speckle size" in res.output and "subset for 0.02 px" in res.output
    assert len(report["inputs"]["reference"]["sha256"]) == 64


def test_inspect_json_on_stdout(noisy_pair):
    res = invoke("inspect", noisy_pair / "ref.tif", "--json", "--quiet")
    assert res.exit_code == 0, res.output
    assert np.isfinite(json.loads(res.output)["speckle_size_px"]["mean"])


@pytest.mark.parametrize("args, fragment", [
    (["--target-std", "0"], "--target-std must be a positive number"),
    (["--subset-size", "30"], "--subset-size must be an odd whole number"),
    (["--subset-size", "401"], "smaller than the 401 px subset"),
])
def test_inspect_refuses_bad_options_in_one_sentence(noisy_pair, args, fragment):
    one_sentence(invoke("inspect", noisy_pair / "ref.tif", *args), fragment)


def test_inspect_refuses_a_missing_image_and_images_of_different_sizes(noisy_pair):
    one_sentence(invoke("inspect", noisy_pair / "missing.tif"), "does not exist")
    write_tiff(noisy_pair / "small.tif", np.zeros((50, 60), np.uint8))
    one_sentence(invoke("inspect", noisy_pair / "ref.tif", noisy_pair / "small.tif"), "differ in size")
    assert not (noisy_pair / "report.json").exists()
