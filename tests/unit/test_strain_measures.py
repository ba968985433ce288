"""Finite strain measures (Green-Lagrange, Hencky), principal strains, von Mises; closed loops at 10-50 %."""

from __future__ import annotations

import numpy as np
import pytest

from dicpipe.errors import ParameterError
from dicpipe.fields import DisplacementField
from dicpipe.io.fieldfiles import load_strain, save_strain
from dicpipe.strain import STRAIN_MEASURES, compute_strain, green_lagrange, hencky, principal_strains


def rotation(degrees):
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def exact(F):
    """Green-Lagrange and right Hencky strain of one F, by a general eigen-decomposition."""
    C = F.T @ F
    values, vectors = np.linalg.eigh(C)
    log_u = vectors @ np.diag(0.5 * np.log(values)) @ vectors.T
    return 0.5 * (C - np.eye(2)), log_u


def components(F):
    H = F - np.eye(2)
    return H[0, 0], H[0, 1], H[1, 0], H[1, 1]  # dudx, dudy, dvdx, dvdy


@pytest.mark.parametrize("stretch", [0.10, 0.20, 0.30, 0.45, 0.50])
@pytest.mark.parametrize("angle", [0.0, 17.0, -40.0])
def test_finite_measures_match_their_definitions(stretch, angle):
    # stretch along a direction at 25 degrees, lateral contraction, a shear, then a rigid rotation
    Q = rotation(25.0)
    U = Q @ np.diag([1 + stretch, 1 - 0.3 * stretch]) @ Q.T
    F = rotation(angle) @ (U + np.array([[0.0, 0.04], [0.0, 0.0]]))
    E, log_u = exact(F)
    exx, eyy, gxy = green_lagrange(*components(F))
    np.testing.assert_allclose([exx, eyy, gxy / 2], [E[0, 0], E[1, 1], E[0, 1]], rtol=0, atol=1e-14)
    hxx, hyy, hxy = hencky(*components(F))
    np.testing.assert_allclose([hxx, hyy, hxy / 2], [log_u[0, 0], log_u[1, 1], log_u[0, 1]], rtol=0, atol=1e-13)


def test_hencky_and_green_lagrange_ignore_a_rigid_rotation():
    F = rotation(30.0) @ np.diag([1.3, 0.91])
    np.testing.assert_allclose(hencky(*components(F)), [np.log(1.3), np.log(0.91), 0.0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(green_lagrange(*components(F)), [0.5 * (1.3 ** 2 - 1), 0.5 * (0.91 ** 2 - 1), 0],
                               rtol=0, atol=1e-14)
    # a pure rotation of 30 degrees: no strain in either measure, -13 % "small strain"
    np.testing.assert_allclose(hencky(*components(rotation(30.0))), 0.0, atol=1e-15)
    assert components(rotation(30.0))[0] == pytest.approx(np.cos(np.radians(30)) - 1)


def test_hencky_refuses_a_folded_material():
    exx, eyy, gxy = hencky(np.array([-1.5, 0.1]), np.zeros(2), np.zeros(2), np.zeros(2))  # F11 = -0.5: det F < 0
    assert np.isnan(exx[0]) and np.isnan(eyy[0]) and np.isnan(gxy[0])
    assert exx[1] == pytest.approx(np.log(1.1))


def test_principal_strains_and_von_mises():
    p = principal_strains(np.array([0.03]), np.array([-0.01]), np.array([0.04]))
    # tensor [[0.03, 0.02], [0.02, -0.01]]: eigenvalues 0.01 +- sqrt(0.02^2 + 0.02^2)
    r = np.hypot(0.02, 0.02)
    np.testing.assert_allclose([p["e1"][0], p["e2"][0]], [0.01 + r, 0.01 - r], rtol=0, atol=1e-15)
    assert p["angle1"][0] == pytest.approx(22.5)  # tan(2 theta) = 2 exy / (exx - eyy) = 1
    # uniaxial incompressible (e2 = -e1/2): the von Mises strain is e1
    p = principal_strains(np.array([0.2]), np.array([-0.1]), np.array([0.0]))
    assert p["von_mises"][0] == pytest.approx(0.2, rel=1e-14)
    # e1 along y: 90 degrees (not -90)
    assert principal_strains(0.0, 0.05, 0.0)["angle1"] == pytest.approx(90.0)


def affine_field(F, *, step=10.0, shape=(15, 17)):
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64) * step
    H = F - np.eye(2)
    u = H[0, 0] * x + H[0, 1] * y
    v = H[1, 0] * x + H[1, 1] * y
    valid = np.ones(shape, bool)
    grads = {name: np.full(shape, value) for name, value in zip(("dudx", "dudy", "dvdx", "dvdy"), components(F))}
    return DisplacementField(x=x, y=y, u=u, v=v, valid=valid, status=np.zeros(shape, np.int8), zncc=np.ones(shape),
                             iterations=np.zeros(shape, np.int16), gradients=grads,
                             meta={"subset_size": 21, "step": step, "scale": {"pixel_size": 0.1, "unit": "mm"}})


@pytest.mark.parametrize("method", ["differentiate", "window", "gradients"])
def test_compute_strain_measures_on_an_affine_field(method):
    F = rotation(12.0) @ np.diag([1.4, 0.88])
    field = affine_field(F)
    E, log_u = exact(F)
    expected = {"small": (F[0, 0] - 1, F[1, 1] - 1, F[0, 1] + F[1, 0]),
                "green-lagrange": (E[0, 0], E[1, 1], 2 * E[0, 1]), "log": (log_u[0, 0], log_u[1, 1], 2 * log_u[0, 1])}
    for measure in STRAIN_MEASURES:
        strain = compute_strain(field, method=method, window=3 if method == "window" else None, measure=measure)
        ok = strain.valid
        assert ok.sum() >= ok.size - 4  # the window method drops the 4 corners (4 of 9 window points)
        for name, value in zip(("exx", "eyy", "gxy"), expected[measure]):
            np.testing.assert_allclose(getattr(strain, name)[ok], value, rtol=0, atol=1e-12)
        assert strain.meta["measure"] == measure and strain.meta["source"]["scale"]["unit"] == "mm"
    with pytest.raises(ParameterError, match="Unknown strain measure"):
        compute_strain(field, method=method, measure="true")


def test_strain_files_record_their_measure_and_old_files_still_load(tmp_path):
    field = affine_field(np.diag([1.2, 0.95]))
    strain = compute_strain(field, method="gradients", measure="log")
    save_strain(tmp_path / "s.npz", strain)
    with np.load(tmp_path / "s.npz") as data:
        assert {"e1", "e2", "angle1", "von_mises"} <= set(data.files)
        np.testing.assert_allclose(data["e1"], np.log(1.2), atol=1e-14)
        np.testing.assert_allclose(data["angle1"], 0.0, atol=1e-12)
    assert load_strain(tmp_path / "s.npz").meta["measure"] == "log"
    # a file of before the measures: no measure in meta, no principal arrays
    np.savez(tmp_path / "old.npz", x=field.x, y=field.y, exx=strain.exx, eyy=strain.eyy, gxy=strain.gxy,
             exy=strain.exy, valid=strain.valid, meta=np.array('{"method": "gradients", "window": null}'))
    old = load_strain(tmp_path / "old.npz")
    assert old.meta["measure"] == "small" and old.meta["method"] == "gradients"


def test_closed_loop_through_simulate_and_correlate_at_20_percent(tmp_path):
    """simulate an affine 20 % stretch with a 10 degree rotation, correlate, and compare every measure."""
    from tests._cli import invoke

    sim = tmp_path / "sim"
    assert invoke("simulate", "-o", sim, "--size", "300", "--field", "affine", "--param", "exx=0.2",
                  "--param", "eyy=-0.06", "--param", "rotation=10", "-q").exit_code == 0
    result = tmp_path / "r.npz"
    res = invoke("correlate", sim / "reference.tif", sim / "deformed.tif", "-o", result, "--subset-size", "31",
                 "--step", "10", "-q")
    assert res.exit_code == 0, res.output
    F = rotation(10.0) @ np.diag([1.2, 0.94])
    E, log_u = exact(F)
    # measured 2026-12-17: median errors <= 5e-5 (GL and log), max deviation from the median 0.0026
    for measure, (exx, eyy) in {"green-lagrange": (E[0, 0], E[1, 1]), "log": (log_u[0, 0], log_u[1, 1])}.items():
        out = tmp_path / f"{measure}.npz"
        res = invoke("strain", result, "-o", out, "--method", "gradients", "--measure", measure, "-q")
        assert res.exit_code == 0, res.output
        strain = load_strain(out)
        ok = strain.valid
        assert ok.sum() > 100 and strain.meta["measure"] == measure
        assert np.median(strain.exx[ok]) == pytest.approx(exx, abs=5e-4)
        assert np.median(strain.eyy[ok]) == pytest.approx(eyy, abs=5e-4)
        assert np.median(strain.gxy[ok]) == pytest.approx(0.0, abs=5e-4)
        # score compares a finite-strain file with the same measure of the truth's gradients
        # (measured bias of exx, eyy: 1.8e-5, -4e-7 Green-Lagrange; 1.2e-5, -1.3e-6 log)
        report_path = tmp_path / f"{measure}.json"
        res = invoke("score", result, "--truth", sim / "truth.json", "--strain", out, "-o", report_path, "-q")
        assert res.exit_code == 0, res.output
        import json

        scored = json.loads(report_path.read_text())["strain"]["gradients"]
        assert abs(scored["exx"]["bias"]) < 5e-4 and abs(scored["eyy"]["bias"]) < 5e-4, scored
    # small strain misses both the finite stretch and the rotation: 0.18 for a 20 % stretch
    small = tmp_path / "small.npz"
    assert invoke("strain", result, "-o", small, "--method", "gradients", "-q").exit_code == 0
    assert abs(np.median(load_strain(small).exx[ok]) - E[0, 0]) > 0.03
