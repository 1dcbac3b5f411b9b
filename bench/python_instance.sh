#!/usr/bin/env bash
# `cranio.Model.instance` from Python vs the Rust call it makes (σ → weights, Eq. 5), issue #35.
#
#   bench/python_instance.sh [SHARED_DATA]
#
# On the Bielefeld mean meshes (SHARED_DATA/bielefeld-mean: 24,574 skin + 69,122 skull vertices)
# with a random core (`random_core_model`, seed 1) at the authors' public size (7 × 4 modes) and
# at the paper's (64 × 32, d_skull + d_fstt = 96, a 2.3 GB core): the median of RUNS calls in
# each language, one after the other, and their ratio (the target is ≤ 1.1). The Python package
# must be installed (`pip install ./crates/cranio-py`) for $PYTHON (default python3); the Rust
# example is built here with `cargo build --release -p cranio --example instance_timing`
# (honouring $CARGO_TARGET_DIR).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
shared="${1:-${CRANIO_SHARED_DATA:-$root/../shared/data}}"
mean="$shared/bielefeld-mean"
python="${PYTHON:-python3}"
if [[ ! -f "$mean/skin.off" || ! -f "$mean/skull.off" ]]; then
  echo "error: $mean: no skin.off / skull.off (give SHARED_DATA)" >&2
  exit 1
fi
target="${CARGO_TARGET_DIR:-$root/target}"
(cd "$root" && cargo build --release -q -p cranio --example instance_timing)
echo "machine: $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)"
for size in "7 4 41" "64 32 9"; do
  read -r rs rf runs <<<"$size"
  rust="$("$target/release/examples/instance_timing" "$mean/skin.off" "$mean/skull.off" "$rs" "$rf" "$runs")"
  py="$("$python" "$root/bench/python_instance.py" "$mean/skin.off" "$mean/skull.off" "$rs" "$rf" "$runs")"
  "$python" - "$rs" "$rf" "$rust" "$py" <<'PY'
import json, sys
rs, rf, rust, py = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), json.loads(sys.argv[4])
r, p = rust["rust_median_s"], py["python_median_s"]
print(f"{rs} x {rf} modes, d_vert {rust['d_vert']}, {rust['runs']} runs: "
      f"Rust {r * 1e3:.2f} ms, Python {p * 1e3:.2f} ms, ratio {p / r:.3f}")
PY
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
