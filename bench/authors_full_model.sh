#!/usr/bin/env bash
# Loads a paper-size authors' model (issue #30): a generated folder with the Bielefeld mean
# meshes (24,574 skin + 69,122 skull vertices, from ../shared/data) and a 281,088 × 64 × 32 f64
# tensor (4.6 GB), read by `cranio instance` (load + Eq. 5 at the mean weights), measured with
# /usr/bin/time -v. Baseline in the same run: the same command on the same folder with a
# 281,088 × 7 × 4 tensor (the published reduced model's size). The folder is deleted at the end
# (and on any exit): it needs 4.6 GB of free disk.
#
# Usage: bench/authors_full_model.sh [CRANIO_BINARY] [SHARED_DATA]
set -euo pipefail
cranio="${1:-target/release/cranio}"
data="${2:-../shared/data}/bielefeld-mean"
work="$(mktemp -d /tmp/cranio-authors-full.XXXXXX)"
trap 'rm -rf "$work"' EXIT

generate() { # generate FOLDER R_SKULL R_FSTT
    mkdir -p "$1"
    cp "$data/skin.off" "$data/skull.off" "$1/"
    python3 - "$1" "$2" "$3" <<'PY'
import sys, numpy as np
folder, r_skull, r_fstt = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
d_vert = 3 * (24574 + 69122)
rng = np.random.default_rng(30)
for name, rows, cols in [("matrix_U_skull.matrix", r_skull, r_skull), ("matrix_U_fstt.matrix", r_fstt, r_fstt)]:
    q, _ = np.linalg.qr(rng.standard_normal((rows, cols)))
    with open(f"{folder}/{name}", "wb") as f:
        f.write(np.array([rows, cols], "<u4").tobytes())
        f.write(np.asfortranarray(q).astype("<f8").tobytes(order="F"))
with open(f"{folder}/mlm_tensor.tensor", "wb") as f:
    f.write(np.array([d_vert, r_skull, r_fstt], "<u4").tobytes())
    row = r_skull * r_fstt
    block = 8192  # rows of mode 0 per write (8192 · 64 · 32 · 8 B = 128 MiB at paper size)
    base = rng.standard_normal(block * row).astype("<f8") * 0.01
    for start in range(0, d_vert, block):
        n = min(block, d_vert - start)
        f.write(base[: n * row].tobytes())
PY
}

measure() { # measure LABEL FOLDER
    local log="$work/$1.time"
    /usr/bin/time -v nice "$cranio" instance --model "$2" --out "$work/out-$1" >/dev/null 2>"$log" || {
        cat "$log" >&2
        exit 1
    }
    local rss seconds
    rss="$(sed -nE 's/.*Maximum resident set size \(kbytes\): ([0-9]+)/\1/p' "$log")"
    seconds="$(sed -nE 's/.*Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (.*)/\1/p' "$log")"
    printf '%-24s tensor %6.2f GB  peak RSS %6.2f GB  wall %s\n' "$1" \
        "$(($(stat -c %s "$2/mlm_tensor.tensor") / 10000000))e-2" "$((rss / 10000))e-2" "$seconds"
    rm -rf "$work/out-$1"
}

generate "$work/reduced" 7 4
measure "reduced (7 x 4)" "$work/reduced"
rm -rf "$work/reduced"
generate "$work/full" 64 32
measure "paper size (64 x 32)" "$work/full"
printf 'f32 core at paper size: %.2f GB; target: peak RSS <= 1.3 x that, <= 30 s\n' \
    "$((281088 * 64 * 32 * 4 / 10000000))e-2"
