"""Benchmarks of strain and scoring: the paper's strain comparison, noise estimates, speed.

Run ``python benchmarks/bench_strain_score.py [--section NAME ...]``; each section prints
a table on stdout. Sections:

- ``strain``: the paper's strain study re-created: the cantilever of
  ``simulate_pair(preset="paper-500")`` (500 px, the paper's speckles; here with a light
  optics blur of 0.9 px and read noise of 1 % of full scale), Extended DIC (subset 31,
  step 5), then every strain method of ``dicpipe.strain`` at its default window and at
  a few others; mean absolute error and std of exx, eyy, gxy in microstrain against the
  analytic strain at the points.
- ``noise``: the image-noise estimates of ``dicpipe.score.noise`` on DIC Challenge
  Sample 3 (needs ../shared/realdata): the registered-pair estimate and the one-image
  estimate for each frame, against the noise measured from the zero-shift frame.
- ``loops``: the closed loops of ``tests/integration/test_closed_loop.py`` (240 px,
  speckles 0.03 L, blur 1 px, read noise 200/65535, Extended DIC subset 21 step 8):
  e2e and strain errors for translation, affine and cantilever.
- ``speed``: ``score_field`` and ``compute_strain`` on a 300 x 300-point grid
  (90 000 points), and the CSV/VTK exports.

Timings are wall-clock; on the development machine (2 cores, shared with three other
engineers' jobs) they are pessimistic.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from _table import table  # noqa: E402


def section_strain() -> None:
    from dicpipe.correlate import CorrelateOptions, correlate_pair
    from dicpipe.score.report import score_field
    from dicpipe.score.truth import truth_from_model
    from dicpipe.simulate import simulate_from_options
    from dicpipe.strain import compute_strain

    pair = simulate_from_options(preset="paper-500", blur_sigma=0.9, noise_sigma=655.0, seed=7)
    tick = time.perf_counter()
    field = correlate_pair(pair.reference, pair.deformed, CorrelateOptions(subset_size=31, step=5))
    seconds = time.perf_counter() - tick
    truth = truth_from_model(pair.field, kind="sidecar", description="paper-500 cantilever")
    rows = []
    cases = [("gradients", None), ("gradients-smoothed", None), ("gradients-smoothed", 7),
             ("differentiate", None), ("smooth-differentiate", None), ("smooth-differentiate", 7),
             ("window", None), ("window", 7), ("window", 11)]
    for method, window in cases:
        strain = compute_strain(field, method=method, window=window)
        report = score_field(field, truth, strains=[strain])
        key = [k for k in report["strain"] if k.startswith(method)][-1]
        entry = report["strain"][key]
        rows.append([method, strain.meta["window"], entry["n_scored"],
                     *(f"{entry[c]['mae_microstrain']:.0f} / {entry[c]['std_microstrain']:.0f}"
                       for c in ("exx", "eyy", "gxy"))])
    e2e = report["displacement"]["e2e"]["mean"]
    table(f"strain methods, paper-500 cantilever, Extended DIC subset 31 step 5 "
          f"(e2e mean {e2e:.4f} px, correlation {seconds:.1f} s); mae / std in microstrain",
          ["method", "window (points)", "points", "exx", "eyy", "gxy"], rows)
    values = pair.field.evaluate(field.x[field.valid], field.y[field.valid])
    print(f"\ntrue strain range at the points (microstrain): exx {1e6 * values.dudx.min():.0f}..{1e6 * values.dudx.max():.0f}, "
          f"gxy {1e6 * (values.dudy + values.dvdx).min():.0f}..{1e6 * (values.dudy + values.dvdx).max():.0f}")


def section_noise() -> None:
    from dicpipe.correlate import CorrelateOptions, correlate_pair
    from dicpipe.io.images import read_image
    from dicpipe.score.noise import estimate_noise_from_pair, estimate_noise_sigma

    folder = REPO.parent / "shared" / "realdata" / "dicchallenge1_sample3_translation"
    if not folder.is_dir():
        print("\n## noise\n\n../shared/realdata is absent; skipped")
        return
    reference = read_image(folder / "Sample3 Reference.tif").data
    zero = read_image(folder / "Sample3-000 X0.00 Y0.00 N2 C0 R0.tif").data
    truth = float(np.std((reference - zero)[20:-20, 20:-20].astype(np.float64)) / np.sqrt(2))
    rows = []
    for k in range(0, 11, 2):
        name = f"Sample3-{k:03d} X{k / 10:.2f} Y{k / 10:.2f} N2 C0 R0.tif"
        deformed = read_image(folder / name).data
        field = correlate_pair(reference, deformed, CorrelateOptions(subset_size=21, step=10,
                                                                     roi=(100, 100, 412, 412)))
        ok = field.valid
        pair = estimate_noise_from_pair(reference, deformed, field.x[ok], field.y[ok], field.u[ok], field.v[ok],
                                        subset_size=21, gradients={n: g[ok] for n, g in field.gradients.items()})
        from dicpipe.score.report import score_field
        from dicpipe.score.truth import affine_truth

        report = score_field(field, affine_truth(u0=k / 10, v0=k / 10), reference_image=reference,
                             deformed_image=deformed)
        noise = report["noise"]
        rows.append([name, f"{pair:.3f}", f"{estimate_noise_sigma(deformed):.3f}",
                     f"{noise['predicted_std_u']:.4f}", f"{report['displacement']['u']['std']:.4f}",
                     f"{noise['ratio_u']:.2f} / {noise['ratio_v']:.2f}"])
    table(f"noise sigma estimates, DIC Challenge Sample 3 (zero-shift pair gives {truth:.3f} grey levels); "
          f"Extended DIC subset 21 step 10, ROI 100..412",
          ["deformed frame", "registered pair", "one image (Immerkaer, median)", "predicted std u (px)",
           "measured std u (px)", "measured / predicted u / v"], rows)


def section_loops() -> None:
    from dicpipe.correlate import CorrelateOptions, correlate_pair
    from dicpipe.score.report import score_field
    from dicpipe.score.truth import truth_from_model
    from dicpipe.simulate import simulate_from_options
    from dicpipe.strain import compute_strain

    rows = []
    for field_name, params, seed in [("translation", {"u": 0.37, "v": -0.21}, 1),
                                     ("affine", {"exx": 0.004, "eyy": -0.002, "gxy": 0.003}, 2),
                                     ("cantilever", {}, 3)]:
        pair = simulate_from_options(width=240, field=field_name, field_params=params, speckle_size=0.03,
                             speckle_spacing=0.03, blur_sigma=1.0, noise_sigma=200.0, seed=seed)
        result = correlate_pair(pair.reference, pair.deformed, CorrelateOptions(subset_size=21, step=8))
        truth = truth_from_model(pair.field, kind="sidecar", description=field_name, noise_sigma=200.0)
        strains = [compute_strain(result, method=m) for m in ("window", "smooth-differentiate")]
        report = score_field(result, truth, strains=strains)
        d = report["displacement"]
        st = report["strain"]
        rows.append([field_name, report["n_scored"], f"{d['e2e']['mean']:.4f}", f"{d['u']['bias']:+.4f}",
                     f"{d['v']['bias']:+.4f}",
                     *(f"{st[m]['exx']['mae_microstrain']:.0f} / {st[m]['gxy']['mae_microstrain']:.0f}"
                       for m in ("gradients", "window", "smooth-differentiate"))])
    table("closed loops, 240 px, subset 21 step 8 (strain: exx / gxy mae in microstrain, default windows)",
          ["field", "points", "e2e mean px", "u bias px", "v bias px", "gradients", "window",
           "smooth-differentiate"], rows)


def section_speed() -> None:
    from dicpipe.export import to_csv_text, to_vtk_text
    from dicpipe.fields import DisplacementField
    from dicpipe.score.report import score_field
    from dicpipe.score.truth import affine_truth
    from dicpipe.strain import compute_strain

    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:300, 0:300].astype(float) * 5.0
    u = 0.01 * x + rng.normal(0, 0.01, x.shape)
    v = -0.005 * y + rng.normal(0, 0.01, x.shape)
    grads = {k: rng.normal(0, 1e-3, x.shape) for k in ("dudx", "dudy", "dvdx", "dvdy")}
    field = DisplacementField(x=x, y=y, u=u, v=v, valid=np.ones(x.shape, bool), status=np.zeros(x.shape, np.int8),
                              zncc=np.ones(x.shape), iterations=np.full(x.shape, 3, np.int16), gradients=grads,
                              meta={"options": {"subset_size": 31, "step": 5}})
    truth = affine_truth(dudx=0.01, dvdy=-0.005)
    rows = []
    for name, call in [
        ("compute_strain differentiate", lambda: compute_strain(field, method="differentiate")),
        ("compute_strain smooth-differentiate (window 7)",
         lambda: compute_strain(field, method="smooth-differentiate", window=7)),
        ("compute_strain window (window 11)", lambda: compute_strain(field, method="window", window=11)),
        ("score_field (with the result's gradients)", lambda: score_field(field, truth)),
        ("export CSV text", lambda: to_csv_text(field)),
        ("export VTK text", lambda: to_vtk_text(field)),
    ]:
        tick = time.perf_counter()
        call()
        rows.append([name, f"{time.perf_counter() - tick:.3f}"])
    table("speed on 90 000 points (300 x 300 grid), seconds", ["operation", "s"], rows)
    import resource

    y, x = np.mgrid[0:2000, 0:2000].astype(float)
    big = DisplacementField(x=x, y=y, u=0.01 * x + rng.normal(0, 0.01, x.shape), v=np.zeros(x.shape),
                            valid=np.ones(x.shape, bool), status=np.zeros(x.shape, np.int8), zncc=np.ones(x.shape),
                            iterations=np.zeros(x.shape, np.int16))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tick = time.perf_counter()
    compute_strain(big, method="window", window=15)
    seconds = time.perf_counter() - tick
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\ncompute_strain window 15 on 4 000 000 points (2000 x 2000, step 1): {seconds:.1f} s, "
          f"peak RSS {before:.0f} -> {after:.0f} MB (inputs included; blocks of 2^18 points)")


SECTIONS = {"strain": section_strain, "noise": section_noise, "loops": section_loops, "speed": section_speed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--section", action="append", choices=list(SECTIONS),
                        help="run only these sections (repeatable); default all")
    args = parser.parse_args()
    for name in args.section or list(SECTIONS):
        SECTIONS[name]()


if __name__ == "__main__":
    main()
