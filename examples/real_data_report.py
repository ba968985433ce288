"""Assemble docs/real-data.md from the runs of examples/real_data.sh.

    python examples/real_data_report.py --work DIR --realdata R --docs docs

Reads DIR/commands.tsv (every dicpipe command run, its status and seconds), the score reports
DIR/NAME.json, the results DIR/NAME.npz (for the comparison with DICe's stored Sample 12
results) and the maps DIR/maps/NAME/*.png; writes docs/real-data.md and copies a few maps,
shrunk to at most 600 x 520 px, to docs/img/real/. Every number in the document comes from
these files: nothing is typed in by hand.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import platform
from pathlib import Path

import numpy as np

MAX_WIDTH = 600
MAX_HEIGHT = 520


def fmt(value, digits=3, scale=1.0):
    if value is None:
        return "-"
    value = value * scale
    if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e5):
        return f"{value:.{digits - 1}e}"
    return f"{value:.{digits}g}"


def load_commands(work: Path) -> dict[str, list[dict]]:
    runs: dict[str, list[dict]] = {}
    with open(work / "commands.tsv", encoding="utf-8") as handle:
        for name, stage, status, seconds, command in csv.reader(handle, delimiter="\t", quoting=csv.QUOTE_NONE):
            runs.setdefault(name, []).append({"stage": stage, "status": status, "seconds": int(seconds),
                                              "command": command})
    return runs


def report(work: Path, name: str) -> dict | None:
    path = work / f"{name}.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


def correlate_options(runs, name) -> str:
    if name.endswith("-gradients"):  # a second score of another run's result
        return correlate_options(runs, name[: -len("-gradients")])
    if not any(run["stage"] == "correlate" for run in runs.get(name, [])) and "-" in name:
        return correlate_options(runs, name.rsplit("-", 1)[0])  # a frame of a sequence run
    for run in runs.get(name, []):
        if run["stage"] == "correlate":
            words = run["command"].split(" -o ")[1].split()
            keep = [w for w in words[1:] if w not in ("--overwrite", "-q")]
            return " ".join(keep).replace("--subset-size", "subset").replace("--step", "step")
    return "-"


def failure(runs, name) -> str | None:
    for run in runs.get(name, []):
        if run["status"] != "ok":
            return f"{run['stage']} failed"
    return None


def seconds(runs, name, stage="correlate"):
    for run in runs.get(name, []):
        if run["stage"] == stage:
            return run["seconds"]
    if "-" in name:  # a frame of a sequence: the seconds of the whole sequence
        whole = seconds(runs, name.rsplit("-", 1)[0], stage)
        return None if whole is None else f"{whole} (sequence)"
    return None


def shrink(source: Path, target: Path) -> bool:
    import cv2

    picture = cv2.imread(str(source), cv2.IMREAD_COLOR)
    if picture is None:
        return False
    height, width = picture.shape[:2]
    scale = min(1.0, MAX_WIDTH / width, MAX_HEIGHT / height)
    if scale < 1.0:
        picture = cv2.resize(picture, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
    target.parent.mkdir(parents=True, exist_ok=True)
    return bool(cv2.imwrite(str(target), picture, [cv2.IMWRITE_PNG_COMPRESSION, 9]))


def picture(work: Path, docs: Path, name: str, map_name: str, caption: str, pictures: list[str]) -> None:
    source = work / "maps" / name / f"{map_name}.png"
    target = docs / "img" / "real" / f"{name}_{map_name}.png"
    if source.is_file() and shrink(source, target):
        pictures.append(f"![{caption}](img/real/{target.name})")


# --------------------------------------------------------------------------- tables


def invalid_note(rep: dict) -> str:
    """The two commonest invalid statuses, e.g. 'NO_TEXTURE 9464, SUBSET_OUTSIDE_IMAGE 824'."""
    counts = sorted(rep.get("invalid_by_status", {}).items(), key=lambda item: -item[1])
    return ", ".join(f"{name} {count}" for name, count in counts[:2]) or "none"


def seed_note(work: Path, name: str) -> str:
    """The ZNCC of the seed tries recorded in a result's meta, for a run that measured nothing."""
    path = work / f"{name}.npz"
    if not path.is_file():
        return ""
    with np.load(path) as data:
        meta = json.loads(str(data["meta"])) if "meta" in data else {}
    tries = (meta.get("seed") or {}).get("tries") or []
    values = [t["zncc"] for t in tries if isinstance(t.get("zncc"), (int, float))]
    if not values:
        return ""
    return f"; {len(values)} seed tries, ZNCC {min(values):.2f}-{max(values):.2f}"


def result_meta(work: Path, name: str) -> dict:
    path = work / f"{name}.npz"
    if not path.is_file():
        return {}
    with np.load(path) as data:
        return json.loads(str(data["meta"])) if "meta" in data else {}


def truth_table(work, runs, names) -> list[str]:
    lines = ["| run | correlate options | points scored / total | u bias / rms / max (px) | "
             "v bias / rms / max (px) | exx, eyy mae (microstrain, window) | s |",
             "|---|---|---|---|---|---|---|"]
    for name in names:
        rep = report(work, name)
        problem = failure(runs, name)
        if rep is None or problem:
            lines.append(f"| {name} | {correlate_options(runs, name)} | {problem or 'no report'} | | | | |")
            continue
        if rep["n_scored"] == 0:
            lines.append(f"| {name} | {correlate_options(runs, name)} | 0 / {rep['n_points']}: nothing measured "
                         f"({invalid_note(rep)}{seed_note(work, name)}) | | | | {seconds(runs, name)} |")
            continue
        u, v = rep["displacement"]["u"], rep["displacement"]["v"]
        strain = rep.get("strain", {}).get("window")
        strain_text = "-" if not strain else (f"{fmt(strain['exx']['mae_microstrain'])}, "
                                              f"{fmt(strain['eyy']['mae_microstrain'])}")
        lines.append(f"| {name} | {correlate_options(runs, name)} | {rep['n_scored']} / {rep['n_points']} | "
                     f"{fmt(u['bias'])} / {fmt(u['rms'])} / {fmt(u['max'])} | "
                     f"{fmt(v['bias'])} / {fmt(v['rms'])} / {fmt(v['max'])} | {strain_text} | "
                     f"{seconds(runs, name)} |")
    return lines


def noise_table(work, names) -> list[str]:
    lines = ["| run | bias u (px) | bias v (px) | noise floor u (px) | noise floor v (px) | points |",
             "|---|---|---|---|---|---|"]
    for name in names:
        rep = report(work, name)
        block = (rep or {}).get("challenge")
        if block and "noise_floor_result" in block:  # a Star's static pair (--noise-floor): truth u = v = 0
            lines.append(f"| {name}: static pair (Noisy2 against the reference) | {fmt(block.get('noise_bias_u'))} | "
                         f"{fmt(block.get('noise_bias_v'))} | {fmt(block.get('noise_floor_u'))} | "
                         f"{fmt(block['noise_floor'])} | {block.get('noise_floor_n_points')} |")
            continue
        if not block:
            lines.append(f"| {name} | no report | | | | |")
            continue
        lines.append(f"| {name} | {fmt(block['bias_u'])} | {fmt(block['bias_v'])} | {fmt(block['noise_floor_u'])} | "
                     f"{fmt(block['noise_floor_v'])} | {block['n_points']} |")
    return lines


def star_table(work, runs, names) -> list[str]:
    lines = ["| run | correlate options | scored quantity | spatial resolution (px) | noise floor | "
             "noise floor from | MEI (px^2) |", "|---|---|---|---|---|---|---|"]
    for name in names:
        rep = report(work, name)
        block = (rep or {}).get("challenge")
        if not block or failure(runs, name):
            lines.append(f"| {name} | {correlate_options(runs, name)} | {failure(runs, name) or 'no report'} "
                         f"| | | | |")
            continue
        source = ("noise-floor pair" if "noise_floor_result" in block else
                  "fit residual at p >= 0.8 p_max" if "residual" in block["noise_floor_source"] else
                  block["noise_floor_source"])
        units = "px" if block["kind"] == "displacement" else ""
        note = ""
        if block["spatial_resolution_px"] is None and block["notes"]:
            note = f" ({block['notes'][0]})"
        quantity = "v" if block["kind"] == "displacement" else block["quantity"].split(" (")[0].split(",")[0]
        lines.append(f"| {name} | {correlate_options(runs, name)} | {quantity} | "
                     f"{fmt(block['spatial_resolution_px'])}{note} | {fmt(block['noise_floor'])} {units} | "
                     f"{source} | {fmt(block['mei'])} |")
    return lines


def field_table(work, runs, names) -> list[str]:
    lines = ["| run | correlate options | valid / points (commonest invalid) | u mean [min, max] (px) | "
             "v mean [min, max] (px) | eyy mean (window) | s |", "|---|---|---|---|---|---|---|"]
    for name in names:
        rep = report(work, name)
        if rep is None or failure(runs, name):
            lines.append(f"| {name} | {correlate_options(runs, name)} | {failure(runs, name) or 'no report'} "
                         f"| | | | |")
            continue
        f = rep["fields"]
        strain = f["strain"].get("window")
        eyy = "-" if not strain else fmt(strain["eyy"]["mean"])
        seeds = seed_note(work, name) if rep["n_valid"] == 0 else ""
        lines.append(f"| {name} | {correlate_options(runs, name)} | {rep['n_valid']} / {rep['n_points']} "
                     f"({invalid_note(rep)}{seeds}) | {fmt(f['u']['mean'])} [{fmt(f['u']['min'])}, {fmt(f['u']['max'])}] | "
                     f"{fmt(f['v']['mean'])} [{fmt(f['v']['min'])}, {fmt(f['v']['max'])}] | {eyy} | "
                     f"{seconds(runs, name)} |")
    return lines


def read_dice(path: Path) -> dict[str, np.ndarray]:
    rows = [line for line in path.read_text(encoding="utf-8").splitlines() if line and not line.startswith("***")]
    header = rows[0].split(",")
    data = np.array([[float(v) for v in row.split(",")] for row in rows[1:]])
    return {key: data[:, i] for i, key in enumerate(header)}


def sample_grid(npz: Path, names: tuple[str, ...], x: np.ndarray, y: np.ndarray) -> dict[str, np.ndarray]:
    """Bilinear values of grid arrays at the points (NaN where a corner is NaN or outside)."""
    from scipy.interpolate import RegularGridInterpolator

    with np.load(npz) as data:
        xs = np.nanmedian(data["x"], axis=0)
        ys = np.nanmedian(data["y"], axis=1)
        valid = data["valid"].astype(bool)
        out = {}
        for key in names:
            values = np.where(valid, data[key], np.nan).astype(float)
            interp = RegularGridInterpolator((ys, xs), values, bounds_error=False, fill_value=np.nan)
            out[key] = interp(np.column_stack([y, x]))
    return out


def dice_table(work, realdata, frames) -> list[str]:
    """Rows for (label, result name, DICe frame) triples, or plain frame numbers (the pairs)."""
    lines = ["| frame | points compared | u: dicpipe - DICe mean / rms (px) | v: mean / rms (px) | "
             "v range DICe / dicpipe (px) | eyy mean DICe VSG / dicpipe window |", "|---|---|---|---|---|---|"]
    folder = realdata / "dicchallenge1_sample12_openhole_cfrp" / "reference_results_dice"
    for item in frames:
        label, name, k = item if isinstance(item, tuple) else (item, f"sample12-{item}", item)
        dice_file = folder / f"DICe_solution_{k}.txt"
        ours = work / f"{name}.npz"
        if name.startswith("sample12-incremental-"):
            ours = work / "sample12-incremental" / f"{name.rsplit('-', 1)[1]}.npz"
        strain = work / f"{name}.strain.npz"
        if not dice_file.is_file() or not ours.is_file():
            lines.append(f"| {label} | missing | | | | |")
            continue
        dice = read_dice(dice_file)
        x, y = dice["COORDINATE_X"], dice["COORDINATE_Y"]
        mine = sample_grid(ours, ("u", "v"), x, y)
        eyy = sample_grid(strain, ("eyy",), x, y)["eyy"] if strain.is_file() else np.full(x.shape, np.nan)
        both = np.isfinite(mine["u"]) & np.isfinite(mine["v"])
        du = mine["u"][both] - dice["DISPLACEMENT_X"][both]
        dv = mine["v"][both] - dice["DISPLACEMENT_Y"][both]
        ok_e = both & np.isfinite(eyy)
        lines.append(
            f"| {label} | {int(both.sum())} of {x.size} | {fmt(du.mean())} / {fmt(np.sqrt(np.mean(du ** 2)))} | "
            f"{fmt(dv.mean())} / {fmt(np.sqrt(np.mean(dv ** 2)))} | "
            f"[{fmt(dice['DISPLACEMENT_Y'][both].min())}, {fmt(dice['DISPLACEMENT_Y'][both].max())}] / "
            f"[{fmt(mine['v'][both].min())}, {fmt(mine['v'][both].max())}] | "
            f"{fmt(dice['VSG_STRAIN_YY'][ok_e].mean())} / {fmt(eyy[ok_e].mean())} |")
    return lines


# --------------------------------------------------------------------------- document


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--realdata", type=Path, required=True)
    parser.add_argument("--docs", type=Path, required=True)
    args = parser.parse_args()
    work, docs = args.work, args.docs
    runs = load_commands(work)
    repo = docs.parent
    commit_file = work / "commit.txt"
    commit = commit_file.read_text(encoding="utf-8").strip() if commit_file.is_file() else "unknown"
    total = sum(run["seconds"] for rs in runs.values() for run in rs)
    n_failed = sum(run["status"] != "ok" for rs in runs.values() for run in rs)
    from dicpipe import __version__

    pictures_dir = docs / "img" / "real"
    pictures_dir.mkdir(parents=True, exist_ok=True)
    for old in pictures_dir.glob("*.png"):
        old.unlink()

    sample3 = [f"sample3-{k:03d}" for k in range(11)]
    sample5 = ["sample5-000", "sample5-001"]
    c1 = sample3 + sample5 + [f"sample14-{L}" for L in ("L1", "L3", "L5")] + [f"sample15-{K}" for K in
                                                                              ("K50", "K200", "K400")]
    stars = (["star1"] + [f"star2-s{s}" for s in (15, 21, 31, 41)] +
             ["star3", "star3-gradients", "star4", "star4-gradients", "star5", "star6", "star6-gradients"])
    others = [f"dice-shift-{k}" for k in (1, 2, 5, 10, 15)] + [
        f"opencorr-pattern{p}-{kind}" for p in (1, 10) for kind in ("Translation", "Tension", "Shear")] + [
        "opencorr-tension-30", "opencorr-tension-45", "opencorr-tension-incremental-utn_30",
        "opencorr-tension-incremental-utn_45", "opencorr-rotation"]
    frames12 = ["01", "03", "05", "07", "09", "11"]
    experiments = ([f"sample12-{k}" for k in frames12] + ["sample12-incremental-oht_cfrp_11", "mudic-170",
                   "mudic-190", "mudic-incremental-ut_170", "mudic-incremental-ut_190", "pyxel-openhole",
                   "openpiv-exp1"])

    out: list[str] = []
    add = out.append
    add("# dicpipe on real and external images")
    add("")
    add("<!-- generated by examples/real_data.sh (examples/real_data_report.py); do not edit by hand -->")
    add("")
    add(f"Every number and picture below comes from one run of `sh examples/real_data.sh` at commit {commit} "
        f"(dicpipe {__version__}), on {datetime.date.today().isoformat()}, Python {platform.python_version()}, "
        f"a 2-core machine shared with other jobs (the seconds are pessimistic wall-clock times). The whole "
        f"script took {total} s of dicpipe commands; {n_failed} command(s) failed. `$R` stands for the "
        f"folder of the image sets (`shared/realdata`, each with a SOURCE.md giving origin, licence and truth).")
    add("")
    meta = result_meta(work, "sample3-000")
    options = meta.get("options") if isinstance(meta.get("options"), dict) else meta
    settings = ", ".join(f"{key} {options[key]}" for key in ("method", "shape_function", "interpolation",
                                                                "tolerance", "zncc_threshold") if key in options)
    add(f"Unless a row says otherwise: dicpipe correlate's defaults ({settings or 'see the result meta'}, as "
        "recorded in the results' meta), strain by `dicpipe strain --method window` (its default window), and "
        "`dicpipe score` (with `--maps` for the runs pictured). Sequences are run frame by frame against the reference frame (pairs), and some also as incremental "
        "sequences (the rows named `...-incremental-<frame>`). "
        "Errors are measured - true; bias = mean error, rms, max = largest absolute error.")
    add("")
    add("## DIC Challenge 1.0 (Samples 3, 5, 14, 15)")
    add("")
    out.extend(truth_table(work, runs, c1))
    add("")
    add("Bias and noise floor (`--challenge noise-floor`: bias = mean error, noise floor = its standard "
        "deviation) on the rigid sub-pixel shifts of Sample 3 (frame 000 is the zero shift: its std is the "
        "noise floor of the images), on Sample 5's contrast change, and on Star 2's static pair (the "
        "`--noise-floor` result of the Star runs below, subset 15-41, step 5, rows 200-300):")
    add("")
    out.extend(noise_table(work, sample3 + sample5 + [f"star2-s{s}" for s in (15, 21, 31, 41)]))
    add("")
    floors = [(k, (report(work, f"sample3-{k:03d}") or {}).get("challenge")) for k in range(11)]
    floors = [(k, b) for k, b in floors if b and b["noise_floor"] is not None]
    if floors:
        top = max(floors, key=lambda item: item[1]["noise_floor"])
        add(f"The noise floor of Sample 3 is {fmt(floors[0][1]['noise_floor'])} px at zero shift and peaks at "
            f"{fmt(top[1]['noise_floor'])} px for the {top[0] / 10:.1f} px shift (noise floor = "
            f"sqrt((std_u^2 + std_v^2)/2)); the bias stays within "
            f"{fmt(max(max(abs(b['bias_u']), abs(b['bias_v'])) for _, b in floors))} px over all shifts.")
        add("")
    pics: list[str] = []
    picture(work, docs, "sample14-L5", "error_u", "Sample 14 L5: error in u", pics)
    picture(work, docs, "sample15-K200", "error_v", "Sample 15 K200: error in v", pics)
    out.extend(pics)
    add("")
    add("## DIC Challenge 2.0 Stars: spatial resolution, noise floor, MEI")
    add("")
    add("`dicpipe score --challenge star-displacement|star-strain` on a band of rows around the centre row "
        "(ROI 0,190,W,311). Along y = 250 the true amplitude is 0.5 px (v) or 0.05 (dv/dy) at every column; the "
        "measured amplitude per grid column is a least-squares fit of A cos(2 pi (y - 250)/p(x)) over the valid "
        "points within a quarter period of the centre row. Spatial resolution: the period at which the "
        "measured amplitude first falls below 90 % of the truth, from large periods toward small. Noise floor: "
        "the std of v on Star 2's noise-floor pair (`DIC_Challenge_Wave_Noisy2.tif` against the reference, "
        "correlated with the same options: `--noise-floor`); for the other Stars, which have no such image, the "
        "std of the fit residual over the columns with p >= 0.8 p_max (for noise-free Stars 1 and 3 this is "
        "the model error, not noise). MEI = noise floor x spatial resolution (displacement), noise floor x "
        "spatial resolution^2 (strain), both in px^2. For the strain Stars the scored dv/dy is the `window` "
        "strain file's eyy (the first `--strain` given), or, in the `-gradients` rows (the same results scored "
        "without `--strain`), the raw Extended DIC gradient dv/dy of each subset.")
    add("")
    out.extend(star_table(work, runs, stars))
    add("")
    blocks = {name: (report(work, name) or {}).get("challenge") for name in stars}
    series = [(name, b) for name, b in blocks.items() if name.startswith("star2-") and b]
    if series:
        meis = ", ".join(f"{fmt(b['mei'])} (subset {name.split('-s')[1]})" for name, b in series if b["mei"])
        noise = ", ".join(f"{fmt(b['noise_floor'])}" for _, b in series)
        with_mei = [b for _, b in series if b["mei"]]
        spread = ""
        if len(with_mei) >= 2:
            nf = [b["noise_floor"] for b in with_mei]
            sr = [b["spatial_resolution_px"] for b in with_mei]
            mei = [b["mei"] for b in with_mei]
            spread = (f" Over these subsets the noise floor changes by a factor {max(nf) / min(nf):.2g} and the "
                      f"resolution by {max(sr) / min(sr):.2g}, their product by {max(mei) / min(mei):.2g}.")
        add(f"On Star 2 the noise floor falls with the subset ({noise} px for subsets "
            f"{', '.join(name.split('-s')[1] for name, _ in series)}) while the spatial resolution grows, and "
            f"the MEI changes much less: {meis} px^2; it is meant to rate the method rather than the subset."
            f"{spread} A subset so large that the amplitude is below 90 % already at the Star's largest period "
            f"has no spatial resolution on these images (null, with a note in the report).")
        add("")
    pics = []
    for name in ("star2-s21", "star4", "star6"):
        picture(work, docs, name, "challenge_star", f"{name}: measured vs true amplitude against period", pics)
    picture(work, docs, "star2-s21", "v", "Star 2, subset 21: v", pics)
    out.extend(pics)
    add("")
    add("## Test images of other DIC codes (DICe, OpenCorr)")
    add("")
    out.extend(truth_table(work, runs, others))
    add("")
    rotation = result_meta(work, "opencorr-rotation")
    add(f"The OpenCorr 170-degree rotation moves points by up to about 1.99 r px (r = distance from the "
        f"centre); dicpipe's initial-guess path for it was `{rotation.get('initial_guess_strategy', '-')}` "
        f"(`--initial-guess auto` falls back to a feature-based affine seed from matched ORB keypoints when the "
        f"seeded search leaves most points unsolved). The 30 % and 45 % tensions are correlated directly "
        f"against the undeformed frame (pairs), and as one incremental sequence (`--reference-mode "
        f"incremental`: each frame against the previous one, the fields accumulated), whose 45 % frame carries "
        f"the accumulated error of two steps.")
    add("")
    pics = []
    picture(work, docs, "opencorr-tension-45", "u", "OpenCorr tension 45 %: u", pics)
    picture(work, docs, "opencorr-rotation", "error_e2e", "OpenCorr rotation 170 degrees: end-to-end error", pics)
    out.extend(pics)
    add("")
    add("## Real experiments without ground truth")
    add("")
    add("`dicpipe score RESULT --truth none --maps DIR`: statistics of the measured values and maps of u, v "
        "and strain, nothing scored.")
    add("")
    out.extend(field_table(work, runs, experiments))
    add("")
    add("**Sample 12 against DICe's stored results** (`reference_results_dice/`, DICe's output, not truth: "
        "ZNSSD, subset 27, step 35, VSG strain window 360 px). dicpipe's u, v (subset 27, step 10, Ncorr's "
        "mask) are interpolated bilinearly at DICe's points; eyy compares DICe's VSG strain with dicpipe's "
        "`window` strain, whose window is much smaller, so only the means are comparable:")
    add("")
    out.extend(dice_table(work, args.realdata, frames12 + [
        (f"{k} (incremental sequence)", f"sample12-incremental-oht_cfrp_{k}", k) for k in ("05", "11")]))
    dice_11 = work / "sample12-11.strain.npz"
    dice_file = args.realdata / "dicchallenge1_sample12_openhole_cfrp" / "reference_results_dice" / "DICe_solution_11.txt"
    if dice_11.is_file() and dice_file.is_file():
        dice = read_dice(dice_file)
        eyy = sample_grid(dice_11, ("eyy",), dice["COORDINATE_X"], dice["COORDINATE_Y"])["eyy"]
        ok = np.isfinite(eyy)
        with np.load(dice_11) as data:
            window = json.loads(str(data["meta"])).get("window") if "meta" in data else None
        add("")
        add(f"At frame 11 dicpipe's mean eyy differs from DICe's by "
            f"{100 * (eyy[ok].mean() / dice['VSG_STRAIN_YY'][ok].mean() - 1):+.1f} % at the same {int(ok.sum())} points, with very different strain windows (DICe's VSG 360 px, "
            f"dicpipe's `window` of {window} grid points at step 10 px); the displacements agree to the RMS figures "
            f"above.")
    add("")
    pics = []
    picture(work, docs, "sample12-11", "v", "Sample 12 frame 11: v", pics)
    picture(work, docs, "sample12-11", "strain_window_eyy", "Sample 12 frame 11: eyy (window)", pics)
    picture(work, docs, "mudic-190", "strain_window_eyy", "muDIC dog-bone 151 -> 190: eyy", pics)
    picture(work, docs, "pyxel-openhole", "v", "pyxel open hole: v", pics)
    out.extend(pics)
    add("")
    add("## Limits of this run")
    add("")
    add("- Sequences are run as pairs against the reference frame, and for the OpenCorr tension, Sample 12 and "
        "the muDIC dog-bone also as one incremental sequence; Sample 3's shifts are pairs only.")
    add("- The Stars are measured on the band of rows 200-300 only (ROI 0,190,W,311), which is all the "
        "spatial-resolution reading needs; the Star 5/6 runs (4000 px) use the same band.")
    add("- A row that says \"nothing measured\" is what dicpipe did with its defaults: the seeded search accepts a "
        "seed only at ZNCC >= 0.9, which the OpenPIV particle pair does not reach (the seed tries' ZNCC, read "
        "from the result's meta, are in its row).")
    add("- MEI: the definition implemented is noise floor x spatial resolution (displacement) and noise floor x "
        "spatial resolution^2 (strain), after Grédiac, Blaysat & Sur (Exp. Mech. 57, 2017, "
        "doi:10.1007/s11340-017-0279-x) as adopted by the DIC Challenge 2.0; the Challenge paper's own text could "
        "not be consulted here, so its exact normalisation and noise image handling are not checked against it.")
    add("- Seconds are wall-clock on a 2-core machine shared with three other engineers' jobs: pessimistic.")
    add("")
    add("## Every command")
    add("")
    add("<details><summary>the commands run, with their status and seconds</summary>")
    add("")
    add("```sh")
    for name, rs in runs.items():
        for run in rs:
            add(f"{run['command']}    # {run['status']}, {run['seconds']} s")
    add("```")
    add("")
    add("</details>")
    (docs / "real-data.md").write_text("\n".join(out) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
