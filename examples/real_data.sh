#!/bin/sh
# Run dicpipe on every external image set in shared/realdata and write docs/real-data.md.
#
#   sh examples/real_data.sh [--work DIR] [--no-docs]
#
# For each set: dicpipe correlate (the options are in the run list below), dicpipe strain where the
# truth has strain, dicpipe score against the published truth (or --truth none for the experiments
# without truth) with --maps, and DIC Challenge metrics (--challenge) for the Stars and the zero-shift
# frames (maps only for the runs the document shows). Every command is written to DIR/commands.tsv; examples/real_data_report.py then reads the
# reports (DIR/*.json) and writes docs/real-data.md with the tables, and copies a few maps, shrunk, to
# docs/img/real/.
#
# Sequences: each deformed frame is correlated against the reference frame (pairs); the OpenCorr tension,
# Sample 12 and the muDIC dog-bone are also run as one incremental sequence (--reference-mode incremental).
# The Stars are measured on a band of rows around the centre row y = 250 (ROI 0,190,W,311), which is
# where the Challenge reads its spatial resolution.
#
# Environment: DICPIPE_REALDATA (default: ../shared/realdata beside the repository), DICPIPE (the
# command, default dicpipe), PYTHON (default python3). Exit status 1 if a run failed (the others are kept
# and the failure is written into the document).
set -eu

here=$(cd "$(dirname "$0")" && pwd)
repo=$(dirname "$here")
work=real-data-work
docs=1
while [ $# -gt 0 ]; do
    case "$1" in
        --work) work=$2; shift ;;
        --no-docs) docs=0 ;;
        *) echo "usage: sh examples/real_data.sh [--work DIR] [--no-docs]" >&2; exit 2 ;;
    esac
    shift
done
R=${DICPIPE_REALDATA:-$(dirname "$repo")/shared/realdata}
DICPIPE=${DICPIPE:-dicpipe}
PYTHON=${PYTHON:-python3}
if [ ! -d "$R" ]; then
    echo "Error: the realdata folder $R does not exist; set DICPIPE_REALDATA." >&2
    exit 2
fi
mkdir -p "$work"
commands="$work/commands.tsv"
: > "$commands"
# the code that made these numbers: the commit, and whether dicpipe/ had uncommitted changes
if commit=$(git -C "$repo" rev-parse --short HEAD 2> /dev/null); then
    if [ -n "$(git -C "$repo" status --porcelain -- dicpipe 2> /dev/null)" ]; then
        commit="$commit (with uncommitted changes in dicpipe/)"
    fi
else
    commit=unknown
fi
echo "$commit" > "$work/commit.txt"
failed=0
with_maps="sample14-L5 sample15-K200 star2-s21 star4 star6 opencorr-tension-45 opencorr-rotation sample12-11
mudic-190 pyxel-openhole"
with_maps=$(echo $with_maps)

# log NAME STAGE ARGS...: run one dicpipe command, record it (with $R for the realdata folder)
log() {
    log_name=$1; log_stage=$2; shift 2
    line=$(printf '%s ' "$@" | sed "s|$R|\$R|g; s|$work/||g")
    start=$(date +%s)
    if "$DICPIPE" "$@" > /dev/null 2> "$work/$log_name.$log_stage.log"; then
        status=ok
    else
        status=failed
        failed=1
    fi
    end=$(date +%s)
    printf '%s\t%s\t%s\t%s\t%s\n' "$log_name" "$log_stage" "$status" "$((end - start))" "dicpipe ${line% }" >> "$commands"
    [ "$status" = ok ]
}

# pair NAME REF DEF TRUTH CHALLENGE NOISE_PAIR [correlate options...]: correlate, strain (window) and
# score with maps; CHALLENGE and NOISE_PAIR are - for none
pair() {
    name=$1; ref=$2; def=$3; truth=$4; challenge=$5; noise_pair=$6; shift 6
    log "$name" correlate correlate "$ref" "$def" -o "$work/$name.npz" --overwrite -q "$@" || return 0
    log "$name" strain strain "$work/$name.npz" -o "$work/$name.strain.npz" --method window --overwrite -q || return 0
    set -- score "$work/$name.npz" --truth "$truth" --strain "$work/$name.strain.npz" -o "$work/$name.json" \
        --overwrite
    # maps (PNG, slow to compress at full image size) only for the runs that docs/real-data.md shows
    case " $with_maps " in
        *" $name "*) set -- "$@" --maps "$work/maps/$name" ;;
    esac
    if [ "$challenge" != - ]; then set -- "$@" --challenge "$challenge"; fi
    if [ "$noise_pair" != - ]; then set -- "$@" --noise-floor "$noise_pair"; fi
    log "$name" score "$@" || true
}

# sequence NAME MODE TRUTH REF FRAME... -- [correlate options...]: one dicpipe correlate over the frames
# (--reference-mode MODE, results in DIR/NAME/<stem>.npz), then strain and score of each frame as NAME-<stem>
sequence() {
    seq=$1; mode=$2; truth=$3; ref=$4; shift 4
    frames=""
    for arg in "$@"; do
        shift
        [ "$arg" = -- ] && break
        frames="$frames $arg"  # no spaces in these file names
    done
    # shellcheck disable=SC2086
    log "$seq" correlate correlate "$ref" $frames -o "$work/$seq" --reference-mode "$mode" --overwrite -q "$@" \
        || return 0
    for frame in $frames; do
        stem=$(basename "$frame"); stem=${stem%.*}
        result="$work/$seq/$stem.npz"
        log "$seq-$stem" strain strain "$result" -o "$work/$seq-$stem.strain.npz" --method window --overwrite -q \
            || continue
        log "$seq-$stem" score score "$result" --truth "$truth" --strain "$work/$seq-$stem.strain.npz" \
            -o "$work/$seq-$stem.json" --overwrite || true
    done
}

# ---------------------------------------------------------------- DIC Challenge 1.0
d="$R/dicchallenge1_sample3_translation"
for k in 000 001 002 003 004 005 006 007 008 009 010; do
    def=$(ls "$d" | grep "^Sample3-$k ")
    pair "sample3-$k" "$d/Sample3 Reference.tif" "$d/$def" "table:$d/ground_truth.csv" noise-floor - \
        --subset-size 21 --step 10
done
d="$R/dicchallenge1_sample5_contrast"
for k in 000 001; do
    def=$(ls "$d" | grep "^Sample5-$k ")
    pair "sample5-$k" "$d/Sample5 Reference.tif" "$d/$def" "table:$d/ground_truth.csv" noise-floor - \
        --subset-size 21 --step 10
done
d="$R/dicchallenge1_sample14_sine_sweep"
for L in L1 L3 L5; do
    pair "sample14-$L" "$d/Sample14 Reference.tif" "$d/Sample14 $L Amp0.1b.tif" "table:$d/ground_truth_u_vs_x.csv" - - \
        --subset-size 21 --step 10 --roi 100,0,2048,589
done
d="$R/dicchallenge1_sample15_vertical_steps"
for K in K50 K200 K400; do
    pair "sample15-$K" "$d/Reference.tif" "$d/P200_${K}_N2.tif" "table:$d/ground_truth_v_vs_y_lagrangian.csv" - - \
        --subset-size 21 --step 10
done

# ---------------------------------------------------------------- DIC Challenge 2.0 Stars
star_disp="expression:u=0,v=0.5*cos(2*pi*(y-250)/(10+0.07*x))"
star_strain="expression:u=0,v=(0.05*(10+0.07*x)/(2*pi))*sin(2*pi*(y-250)/(10+0.07*x))"
star_disp_large="expression:u=0,v=0.5*cos(2*pi*(y-250)/(10+0.0725*x))"
star_strain_large="expression:u=0,v=(0.05*(10+0.0725*x)/(2*pi))*sin(2*pi*(y-250)/(10+0.0725*x))"
band=0,190,2000,311
band_large=0,190,4000,311

d="$R/dicchallenge2_star1_disp_nonoise"
pair star1 "$d/DIC_Challenge_Wave_Reference_NoiseFree.tif" "$d/DIC_Challenge_Wave_Deformed_NoiseFree.tif" "$star_disp" star-displacement - \
    --subset-size 21 --step 5 --roi $band
d="$R/dicchallenge2_star2_disp_noisy"
for s in 15 21 31 41; do
    # the noise-floor pair: the second static image against the reference, same options
    log "star2-noise-s$s" correlate correlate "$d/DIC_Challenge_Wave_Reference_Noisy.tif" \
        "$d/DIC_Challenge_Wave_Noisy2.tif" -o "$work/star2-noise-s$s.npz" --overwrite -q \
        --subset-size $s --step 5 --roi $band || true
    pair "star2-s$s" "$d/DIC_Challenge_Wave_Reference_Noisy.tif" "$d/DIC_Challenge_Wave_Deformed_Noisy.tif" "$star_disp" star-displacement "$work/star2-noise-s$s.npz" \
        --subset-size $s --step 5 --roi $band
done
d="$R/dicchallenge2_star3_strain_nonoise"
pair star3 "$d/DIC_Challenge_Wave_Reference_Strain.tif" "$d/DIC_Challenge_Wave_Deformed_Strain.tif" "$star_strain" star-strain - \
    --subset-size 21 --step 5 --roi $band
d="$R/dicchallenge2_star4_strain_noisy"
pair star4 "$d/DIC_Challenge_Wave_Reference_Strain_Noise.tif" "$d/DIC_Challenge_Wave_Deformed_Strain_Noise.tif" "$star_strain" star-strain - \
    --subset-size 21 --step 5 --roi $band
d="$R/dicchallenge2_star5_disp_large_noisy"
pair star5 "$d/DIC_Challenge_Star_Noise_Ref.tiff" "$d/DIC_Challenge_Star_Noise_Def.tiff" "$star_disp_large" star-displacement - \
    --subset-size 21 --step 5 --roi $band_large
d="$R/dicchallenge2_star6_strain_large_noisy"
pair star6 "$d/DIC_Challenge_Star_Strain_Noise_Ref.tif" "$d/DIC_Challenge_Star_Strain_Noise_Def.tif" "$star_strain_large" star-strain - \
    --subset-size 21 --step 5 --roi $band_large

# the strain Stars again, scored on the raw Extended DIC gradients (dv/dy of each subset) instead of the
# window strain file: the same results, no --strain
for star in star3 star4 star6; do
    case $star in
        star6) truth=$star_strain_large ;;
        *) truth=$star_strain ;;
    esac
    if [ -f "$work/$star.npz" ]; then
        log "$star-gradients" score score "$work/$star.npz" --truth "$truth" --challenge star-strain \
            -o "$work/$star-gradients.json" --overwrite || true
    fi
done

# ---------------------------------------------------------------- other codes' test images
d="$R/dice_integer_pixel_shift"
for k in 1 2 5 10 15; do
    pair "dice-shift-$k" "$d/ref.tif" "$d/def_$k.tif" "table:$d/ground_truth.csv" - - \
        --subset-size 21 --step 10
done
d="$R/opencorr_speckle_affine"
for p in 1 10; do
    for kind in Translation Tension Shear; do
        pair "opencorr-pattern$p-$kind" "$d/Pattern_$p.bmp" "$d/Pattern_${p}_$kind.bmp" "table:$d/ground_truth.csv" - - \
            --subset-size 21 --step 10
    done
done
d="$R/opencorr_boolean_tension_large_strain"
for e in 30 45; do
    pair "opencorr-tension-$e" "$d/utn_00.bmp" "$d/utn_$e.bmp" "table:$d/ground_truth.csv" - - \
        --subset-size 31 --step 40
done
d="$R/opencorr_rotation_170deg"
pair opencorr-rotation "$d/rotation_000.tif" "$d/rotation_170.tif" "rotation:angle=190,x0=256,y0=256" - - \
    --subset-size 31 --step 16

# the same frames as one incremental sequence (each frame against the previous one, fields accumulated)
d="$R/opencorr_boolean_tension_large_strain"
sequence opencorr-tension-incremental incremental "table:$d/ground_truth.csv" "$d/utn_00.bmp" "$d/utn_30.bmp" \
    "$d/utn_45.bmp" -- --subset-size 31 --step 40

# ---------------------------------------------------------------- real experiments (no truth)
d="$R/dicchallenge1_sample12_openhole_cfrp"
for k in 01 03 05 07 09 11; do
    pair "sample12-$k" "$d/oht_cfrp_00.tiff" "$d/oht_cfrp_$k.tiff" none - - \
        --subset-size 27 --step 10 --mask "$d/roi_mask_from_ncorr.png"
done
frames=""
for k in 01 02 03 04 05 06 07 08 09 10 11; do frames="$frames $d/oht_cfrp_$k.tiff"; done
# shellcheck disable=SC2086
sequence sample12-incremental incremental none "$d/oht_cfrp_00.tiff" $frames -- --subset-size 27 --step 10 \
    --mask "$d/roi_mask_from_ncorr.png"
d="$R/mudic_tensile_dogbone"
for k in 170 190; do
    pair "mudic-$k" "$d/ut_151.tif" "$d/ut_$k.tif" none - - \
        --subset-size 31 --step 10 --roi 316,209,524,1056
done
sequence mudic-incremental incremental none "$d/ut_151.tif" "$d/ut_170.tif" "$d/ut_190.tif" -- --subset-size 31 \
    --step 10 --roi 316,209,524,1056
d="$R/pyxel_openhole_composite"
pair pyxel-openhole "$d/zoom-0053_1.tif" "$d/zoom-0070_1.tif" none - - \
    --subset-size 31 --step 10
d="$R/openpiv_exp1_pair"
pair openpiv-exp1 "$d/exp1_001_a.bmp" "$d/exp1_001_b.bmp" none - - \
    --subset-size 31 --step 8

if [ "$docs" = 1 ]; then
    "$PYTHON" "$here/real_data_report.py" --work "$work" --realdata "$R" --docs "$repo/docs"
fi
exit $failed
