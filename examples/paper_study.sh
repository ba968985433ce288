#!/bin/sh
# Reproduce the DISTRESS study (Hassan, Dyskin & MacNish) with the dicpipe commands only.
#
#   sh examples/paper_study.sh [--quick] [--work DIR] [--variants "NAME ..."] [--no-figures]
#
# Image sets: the paper's presets (cantilever, r_a = r_d = 0.01) at 500, 1000 and 2000 px.
# Subset sizes 21 to 101 in steps of 10. Variants:
#   basic           Basic DIC (integer ZNCC search + quadratic peak fit)
#   extended        Extended DIC with dicpipe's defaults when the study was made (quintic B-spline up-sampled 6x,
#                   tolerance 1e-3 px, no prefilter: named by every variant, --interpolation bspline5-up6
#                   --prefilter-sigma 0) and the paper's first-order subsets (--shape-function affine, as every
#                   variant but extended-quadratic)
#   extended-cubic  Extended DIC with plain cv2.remap cubic (--interpolation cubic)
#   extended-paper  Extended DIC as the paper: bicubic spline (--interpolation bspline3), --tolerance paper
#   extended-dense  Extended DIC with the defaults on a dense grid (step 2 px at 500 px, 4 px at 1000 px),
#                   subsets 21, 41, 61: strain as the paper computed it, from nearly every pixel
#   extended-quadratic  Extended DIC with second-order subsets (--shape-function quadratic): the
#                   cantilever's v is cubic in x, which first-order subsets cannot follow in large subsets
#   extended-small  Extended DIC with subsets 7, 11, 15 px: around and below the paper's ss_min
#                   (5, 10, 20 px for the three sizes)
#   extended-bspline3  Extended DIC with the paper's bicubic spline and dicpipe's tolerance (to tell
#                   the interpolation's effect from that of the paper's convergence criteria)
#   basic-8bit, extended-8bit  the same on 8-bit images (256 grey levels, as the paper's)
# Strain by the paper's methods (differentiate, smooth-differentiate, gradients, gradients-smoothed)
# for the 500 and 1000 px sets (Extended DIC with the defaults and dense, the first two for Basic DIC).
#
# Grid: the paper correlates every pixel; here the step grows with the image (6, 12, 24 px), so each
# image has about 80 x 80 points at the same material positions, enough for stable statistics
# (extended-dense checks that a 3-6 times finer grid gives the same displacement errors).
# The search radius covers the largest displacement (1 % of the width) plus 3 px.
#
# Outputs in DIR (default study-work): images-SIZE/ (and images-SIZE-8bit/), results/ (one .npz, .json report and one-row
# .csv per case), study.csv (every case of this run, one row each; its 'label' column is the variant),
# strain.csv (one row per case and strain method), tables/VARIANT.csv, figures/*.png, cases.log
# (seconds per case). A rerun skips the cases whose one-row .csv exists already; the tables and
# figures are remade.
#
# --quick: 500 px only, subsets 21 and 41, step 10, three variants: about a minute on 2 cores
#          (used by tests/integration/test_paper_study.py).
# --variants "NAME ...": run (and tabulate) only these variants, e.g. --variants "basic extended".
# --no-figures: skip dicpipe plot (it needs matplotlib: pip install 'dicpipe[plot]').
# --scheduler local|tcp://HOST:PORT: run the cases' commands on a Dask cluster (pip install
#          'dicpipe[cluster]'; docs/cluster.md) with dicpipe batch, in three rounds (correlate, strain,
#          score; the files of each round in DIR/batch-*.txt); the same cases and the same table as a
#          serial run. --jobs N: the worker processes of --scheduler local (default 2).
# DICPIPE=path/to/dicpipe overrides the command. Exit status 1 if any case failed (the others are kept).
set -eu

quick=0
figures=1
only_variants=""
work=study-work
scheduler=""
jobs=2
while [ $# -gt 0 ]; do
    case "$1" in
        --quick) quick=1 ;;
        --no-figures) figures=0 ;;
        --scheduler)
            [ $# -ge 2 ] || { echo "Error: --scheduler needs local or tcp://HOST:PORT." >&2; exit 2; }
            shift; scheduler="$1" ;;
        --jobs)
            [ $# -ge 2 ] || { echo "Error: --jobs needs a number of worker processes." >&2; exit 2; }
            shift; jobs="$1" ;;
        --variants)
            [ $# -ge 2 ] || { echo "Error: --variants needs a list of variant names." >&2; exit 2; }
            shift; only_variants=$(echo "$1" | tr ',' ' ') ;;
        --work)
            [ $# -ge 2 ] || { echo "Error: --work needs a folder." >&2; exit 2; }
            shift; work="$1" ;;
        -h|--help) awk 'NR == 1 { next } /^#/ { sub(/^# ?/, ""); print; next } { exit }' "$0"; exit 0 ;;
        *) echo "Error: unknown option $1 (use --quick, --work DIR, --variants LIST, --no-figures, --scheduler ADDRESS or --jobs N)." >&2; exit 2 ;;
    esac
    shift
done

DICPIPE=${DICPIPE:-dicpipe}
command -v "$DICPIPE" >/dev/null 2>&1 || {
    echo "Error: $DICPIPE is not on PATH (activate the venv or set DICPIPE=...)." >&2; exit 2; }

if [ "$quick" = 1 ]; then
    sizes="500"
    subsets="21 41"
    variants="basic extended extended-cubic"
else
    sizes="500 1000 2000"
    subsets="21 31 41 51 61 71 81 91 101"
    variants="basic extended extended-cubic extended-paper extended-dense extended-quadratic extended-small"
    variants="$variants extended-bspline3 basic-8bit extended-8bit extended-prefilter extended-corrected"
fi
if [ -n "$only_variants" ]; then
    for name in $only_variants; do
        case " $variants " in
            *" $name "*) ;;
            *) echo "Error: --variants: $name is not a variant of this run (choose from: $variants)." >&2; exit 2 ;;
        esac
    done
    variants="$only_variants"
fi
strain_methods_extended="differentiate smooth-differentiate gradients gradients-smoothed"
strain_methods_basic="differentiate smooth-differentiate"

# step_for SIZE VARIANT: the grid step in px
step_for() {
    if [ "$quick" = 1 ]; then echo 10; return; fi
    if [ "$2" = extended-dense ]; then echo $(($1 / 250)); return; fi
    case "$1" in 500) echo 6 ;; 1000) echo 12 ;; 2000) echo 24 ;; *) echo $(($1 / 80)) ;; esac
}

# subsets_for VARIANT, sizes_for VARIANT
subsets_for() {
    case "$1" in
        extended-dense) echo "21 41 61" ;;
        extended-small) echo "7 11 15" ;;
        *) echo "$subsets" ;;
    esac
}
sizes_for() {
    if [ "$1" = extended-dense ]; then echo "500 1000"; else echo "$sizes"; fi
}

# largest displacement of the preset (1 % of the width) + 3 px
radius_for() { echo $(($1 / 100 + 3)); }

options_for() {
    # every variant names the interpolation and the prefilter it was measured with (the defaults before
    # --interpolation auto and --prefilter-sigma auto), so that the committed figures stay reproducible
    pinned="--interpolation bspline5-up6 --prefilter-sigma 0"
    case "$1" in
        basic) echo "--method basic --prefilter-sigma 0" ;;
        extended) echo "--method extended --shape-function affine $pinned" ;;
        extended-cubic) echo "--method extended --interpolation cubic --shape-function affine --prefilter-sigma 0" ;;
        extended-paper) echo "--method extended --interpolation bspline3 --tolerance paper --shape-function affine --prefilter-sigma 0" ;;
        extended-dense|extended-small) echo "--method extended --shape-function affine $pinned" ;;
        extended-bspline3) echo "--method extended --interpolation bspline3 --shape-function affine --prefilter-sigma 0" ;;
        basic-8bit) echo "--method basic --prefilter-sigma 0" ;;
        extended-8bit) echo "--method extended --shape-function affine $pinned" ;;
        extended-quadratic) echo "--method extended --shape-function quadratic $pinned" ;;
        extended-prefilter) echo "--method extended --prefilter-sigma 1 --shape-function affine --interpolation bspline5-up6" ;;
        extended-corrected) echo "--method extended --prefilter-sigma 1 --curvature-correction --shape-function affine --interpolation bspline5-up6" ;;
    esac
}

strain_methods_for() {
    # the paper's strain study: the 500 and 1000 px sets
    [ "$1" = 2000 ] && return 0
    case "$2" in
        basic) echo "$strain_methods_basic" ;;
        extended|extended-dense) echo "$strain_methods_extended" ;;
    esac
}

mkdir -p "$work/results"
log="$work/cases.log"
failed=0
start=$(date +%s)

# With --scheduler the cases' command lines are collected into one batch file per round and run by
# dicpipe batch (the rounds in order: each needs the files of the one before).
queued=""
if [ -n "$scheduler" ]; then
    for round in correlate strain score; do : > "$work/batch-$round.txt"; done
fi
# quote ARG: ARG in single quotes for a batch row (split as a shell splits it)
quote() { printf "'%s'" "$(printf '%s' "$1" | sed "s/'/'\\\\''/g")"; }

# images_for SIZE VARIANT: the folder of the image set (simulated on first use); the *-8bit variants
# use the same pattern and field quantised to 8 bits (256 grey levels, as the paper's images)
images_for() {
    case "$2" in
        *-8bit) folder="$work/images-$1-8bit"; depth=8 ;;
        *) folder="$work/images-$1"; depth=16 ;;
    esac
    if [ ! -f "$folder/truth.json" ] || [ ! -f "$folder/reference.tif" ] || [ ! -f "$folder/deformed.tif" ]; then
        "$DICPIPE" simulate --preset "paper-$1" --bit-depth "$depth" -o "$folder" --overwrite --quiet >/dev/null
    fi
    echo "$folder"
}

for size in $sizes; do
    radius=$(radius_for "$size")
    for variant in $variants; do
        case " $(sizes_for "$variant") " in *" $size "*) ;; *) continue ;; esac
        images=$(images_for "$size" "$variant")
        step=$(step_for "$size" "$variant")
        for subset in $(subsets_for "$variant"); do
            case_id="$size-s$step-$subset-$variant"
            base="$work/results/$case_id"
            [ -f "$base.csv" ] && continue
            if [ -n "$scheduler" ]; then
                # the same command lines as below, queued for dicpipe batch
                if [ ! -f "$base.npz" ]; then
                    echo "correlate $(quote "$images/reference.tif") $(quote "$images/deformed.tif")" \
                        "-o $(quote "$base.npz") $(options_for "$variant") --subset-size $subset --step $step" \
                        "--search-radius $radius --overwrite --quiet" >> "$work/batch-correlate.txt"
                fi
                strain_opts=""
                for strain_method in $(strain_methods_for "$size" "$variant"); do
                    strain_file="$base-$strain_method.npz"
                    if [ ! -f "$strain_file" ]; then
                        echo "strain $(quote "$base.npz") -o $(quote "$strain_file") --method $strain_method" \
                            "--overwrite --quiet" >> "$work/batch-strain.txt"
                    fi
                    strain_opts="$strain_opts --strain $(quote "$strain_file")"
                done
                rm -f "$base.csv.part"
                echo "score $(quote "$base.npz") --truth $(quote "$images/truth.json")$strain_opts --label $variant" \
                    "-o $(quote "$base.json") --append $(quote "$base.csv.part") --overwrite --quiet" \
                    >> "$work/batch-score.txt"
                queued="$queued $case_id"
                continue
            fi
            case_start=$(date +%s)
            ok=1
            if [ ! -f "$base.npz" ]; then
                # shellcheck disable=SC2046
                "$DICPIPE" correlate "$images/reference.tif" "$images/deformed.tif" -o "$base.npz" \
                    $(options_for "$variant") --subset-size "$subset" --step "$step" \
                    --search-radius "$radius" --overwrite --quiet >/dev/null || ok=0
            fi
            strain_opts=""
            for strain_method in $(strain_methods_for "$size" "$variant"); do
                [ "$ok" = 1 ] || break
                strain_file="$base-$strain_method.npz"
                if [ ! -f "$strain_file" ]; then
                    "$DICPIPE" strain "$base.npz" -o "$strain_file" --method "$strain_method" \
                        --overwrite --quiet >/dev/null || ok=0
                fi
                strain_opts="$strain_opts --strain $strain_file"
            done
            if [ "$ok" = 1 ]; then
                rm -f "$base.csv.part"
                # shellcheck disable=SC2086
                "$DICPIPE" score "$base.npz" --truth "$images/truth.json" $strain_opts --label "$variant" \
                    -o "$base.json" --append "$base.csv.part" --overwrite --quiet >/dev/null \
                    && mv "$base.csv.part" "$base.csv" || ok=0
            fi
            if [ "$ok" = 1 ]; then
                echo "$case_id $(($(date +%s) - case_start))" >> "$log"
            else
                echo "case $case_id failed (see the message above); the other cases go on." >&2
                failed=1
            fi
        done
    done
done
if [ -n "$scheduler" ] && [ -n "$queued" ]; then
    for round in correlate strain score; do
        [ -s "$work/batch-$round.txt" ] || continue
        # a failed row is reported by dicpipe batch; its case is found missing below
        "$DICPIPE" batch "$work/batch-$round.txt" --scheduler "$scheduler" --jobs "$jobs" --quiet >/dev/null || true
    done
    for case_id in $queued; do
        base="$work/results/$case_id"
        if [ -f "$base.csv.part" ]; then
            mv "$base.csv.part" "$base.csv"
            echo "$case_id batch" >> "$log"
        else
            echo "case $case_id failed (see the message above); the other cases go on." >&2
            failed=1
        fi
    done
fi
end=$(date +%s)
echo "cases done in $((end - start)) s (this run; seconds per case in $log)" >&2

# ---------------------------------------------------------------- one table of every case
# Every score table has the same columns, whatever the method and strain files (README, score), so the
# cases' one-row tables are joined by keeping one header. (Each case appends to its own file rather
# than all to study.csv, so that a rerun, or a run of other --variants in the same DIR, tabulates
# exactly this run's cases, once each.)
table="$work/study.csv"
case_files=""
for size in $sizes; do
    for variant in $variants; do
        step=$(step_for "$size" "$variant")
        for subset in $(subsets_for "$variant"); do
            f="$work/results/$size-s$step-$subset-$variant.csv"
            [ -f "$f" ] && case_files="$case_files $f"
        done
    done
done
if [ -z "$case_files" ]; then
    echo "Error: no case was scored; nothing to tabulate." >&2
    exit 1
fi
# shellcheck disable=SC2086
awk 'FNR == 1 { if (NR == 1) { header = $0; first = FILENAME; print } else if ($0 != header) { bad = FILENAME; exit 1 }
               next }
     { print }
     END { if (bad != "") { print "Error: " bad " and " first " have other columns (one is from an older dicpipe); " \
                                  "delete the older to score that case again." > "/dev/stderr"; exit 1 } }' \
    $case_files > "$table.part" || { rm -f "$table.part"; exit 1; }
mv "$table.part" "$table"

csv_split='
# split one CSV line into cell[1..n], keeping quoted cells as they are; returns n
function split_csv(line, cell,    n, i, c, text, quoted) {
    n = 0; text = ""; quoted = 0
    for (i = 1; i <= length(line); i++) {
        c = substr(line, i, 1)
        if (quoted) {
            text = text c
            if (c == "\"") {
                if (substr(line, i + 1, 1) == "\"") { text = text "\""; i++ } else quoted = 0
            }
        } else if (c == "\"") { quoted = 1; text = text c }
        else if (c == ",") { cell[++n] = text; text = "" }
        else text = text c
    }
    cell[++n] = text
    return n
}'

# one table per variant, for the paper-like figures (one line per image size)
mkdir -p "$work/tables"
for variant in $variants; do
    awk -F, -v v="$variant" 'NR == 1 || $1 == v' "$table" > "$work/tables/$variant.csv.part"
    mv "$work/tables/$variant.csv.part" "$work/tables/$variant.csv"
done
# and one per image size, to compare the variants (one line per variant; the 8-bit, dense and small
# variants, which repeat others or use other subsets, have their own figures); the columns before
# image_width hold no comma, so -F, finds it
for size in $sizes; do
    awk -F, -v w="$size" 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "image_width") c = i; print; next }
                         $c == w && $1 !~ /-8bit$/ && $1 != "extended-dense" && $1 != "extended-small"' \
        "$table" > "$work/tables/size-$size.csv.part"
    mv "$work/tables/size-$size.csv.part" "$work/tables/size-$size.csv"
done

# strain in long form: one row per case and strain method, errors in microstrain, with a column
# 'method_size' ("METHOD SIZE px", prefixed by the variant unless it is 'extended') to draw one line
# per strain method and image size
strain_table="$work/strain.csv"
awk "$csv_split"'
NR == 1 {
    n = split_csv($0, head)
    for (i = 1; i <= n; i++) index_of[head[i]] = i
    print "variant,image_width,subset_size,step,strain_method,method_size,n_scored," \
          "exx_mae_microstrain,exx_std_microstrain,eyy_mae_microstrain,eyy_std_microstrain," \
          "gxy_mae_microstrain,gxy_std_microstrain"
    split("differentiate smooth-differentiate gradients gradients-smoothed", methods, " ")
    split("exx eyy gxy", comps, " ")
    next
}
{
    split_csv($0, cell)
    for (m = 1; m <= 4; m++) {
        key = "strain." methods[m] ".exx.mae"
        if (!(key in index_of) || cell[index_of[key]] == "") continue
        line = cell[1] "," cell[index_of["image_width"]] "," cell[index_of["subset_size"]] "," \
               cell[index_of["step"]] "," methods[m] "," (cell[1] == "extended" ? "" : cell[1] " ") methods[m] " " \
               cell[index_of["image_width"]] " px," \
               cell[index_of["n_scored"]]
        for (k = 1; k <= 3; k++) {
            mae = cell[index_of["strain." methods[m] "." comps[k] ".mae"]]
            std = cell[index_of["strain." methods[m] "." comps[k] ".std"]]
            line = line "," (mae == "" ? "" : sprintf("%.6g", mae * 1e6)) "," (std == "" ? "" : sprintf("%.6g", std * 1e6))
        }
        print line
    }
}' "$table" > "$strain_table.part"
mv "$strain_table.part" "$strain_table"
echo "table of every case: $table ($(($(wc -l < "$table") - 1)) rows); strain: $strain_table" >&2

# ---------------------------------------------------------------- figures like the paper's
if [ "$figures" = 1 ]; then
    figs="$work/figures"
    mkdir -p "$figs"
    plot() {
        "$DICPIPE" plot "$@" --overwrite --quiet || { echo "a figure failed: $*" >&2; failed=1; }
    }
    for variant in $variants; do
        t="$work/tables/$variant.csv"
        plot "$t" -o "$figs/e2e-$variant.png" --x subset_size --y e2e_mean --yerr e2e_std --by image_width \
            --logy --title "$variant: mean end-to-end error"
        plot "$t" -o "$figs/u-$variant.png" --x subset_size --y displacement.u.mae --yerr displacement.u.std \
            --by image_width --logy --title "$variant: mean absolute error of u"
        plot "$t" -o "$figs/v-$variant.png" --x subset_size --y displacement.v.mae --yerr displacement.v.std \
            --by image_width --logy --title "$variant: mean absolute error of v"
        plot "$t" -o "$figs/time-$variant.png" --x subset_size --y cost.seconds_per_subset --by image_width \
            --logy --title "$variant: time per subset (whole correlation / points)"
        case "$variant" in
            extended*)
                plot "$t" -o "$figs/iterations-$variant.png" --x subset_size --y cost.mean_iterations \
                    --by image_width --title "$variant: mean Gauss-Newton iterations" ;;
        esac
    done
    for size in $sizes; do
        t="$work/tables/size-$size.csv"
        plot "$t" -o "$figs/e2e-$size.png" --x subset_size --y e2e_mean --by label --logy \
            --title "$size x $size px: mean end-to-end error of every variant"
        plot "$t" -o "$figs/time-$size.png" --x subset_size --y cost.seconds_per_subset --by label --logy \
            --title "$size x $size px: time per subset of every variant"
    done
    # Basic against Extended DIC at every image size in one figure: one line per (size, variant)
    t="$work/tables/basic-extended.csv"
    awk -F, 'NR == 1 || $1 == "basic" || $1 == "extended"' "$table" > "$t.part"
    mv "$t.part" "$t"
    if [ "$(wc -l < "$t")" -gt 1 ]; then
        plot "$t" -o "$figs/e2e-basic-extended.png" --x subset_size --y e2e_mean --by image_width,label --logy \
            --title "Basic and Extended DIC: mean end-to-end error"
    fi
    # strain: one figure per variant, image size and component, one line per strain method
    for variant in basic extended extended-dense; do
        for size in $sizes; do
            t="$work/tables/strain-$variant-$size.csv"
            awk -F, -v v="$variant" -v w="$size" 'NR == 1 || ($1 == v && $2 == w)' "$strain_table" > "$t.part"
            mv "$t.part" "$t"
            [ "$(wc -l < "$t")" -gt 1 ] || continue
            for comp in exx eyy gxy; do
                plot "$t" -o "$figs/strain-$comp-$variant-$size.png" --x subset_size \
                    --y "${comp}_mae_microstrain" --by strain_method --logy \
                    --title "$variant, $size px: mean absolute error of $comp (microstrain)"
            done
        done
    done
    echo "figures in $figs" >&2
fi

echo "$table"
exit "$failed"
