#!/usr/bin/env bash
# The paper's figure of mean end-to-end error against subset size, one line per image size,
# made with the command line only: simulate, correlate and score in a shell loop that appends
# to one table, then dicpipe plot. Usage: benchmarks/sweep_subset.sh [OUTDIR] (default /tmp/dicpipe-sweep).
# The paper's cantilever (preset paper-500: speckle size and spacing 0.01 L) at 250 and 500 px,
# Extended DIC, step 10 px; subsets 21 to 61 px.
set -euo pipefail
out=${1:-/tmp/dicpipe-sweep}
mkdir -p "$out"
rm -f "$out/runs.csv"
for size in 250 500; do
  dicpipe simulate -o "$out/pair-$size" --preset paper-500 --size "$size" --seed 1 --overwrite -q
  for subset in 21 31 41 51 61; do
    dicpipe correlate "$out/pair-$size/reference.tif" "$out/pair-$size/deformed.tif" \
      -o "$out/r-$size-$subset.npz" --subset-size "$subset" --step 10 --overwrite -q
    dicpipe score "$out/r-$size-$subset.npz" --truth "$out/pair-$size/truth.json" --append "$out/runs.csv" -q
  done
done
dicpipe plot "$out/runs.csv" -o "$out/e2e_vs_subset.png" --x subset_size --y e2e_mean --yerr e2e_std \
  --by image_width --title "Extended DIC, the paper's cantilever, step 10 px" --overwrite
column -s, -t < "$out/runs.csv" | cut -c1-160 | head -12
