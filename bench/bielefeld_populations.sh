#!/usr/bin/env bash
# Accuracy on Bielefeld-template populations, one table per population family (issue #28).
#
#   bench/bielefeld_populations.sh [--paper] [--seed S] [--families "NAME …"] [SHARED_DATA]
#
# For each family (`cranio demo --population`: scattered-rbf, articulated, plane-waves by
# default) runs `cranio demo --quick --template-skull … --template-skin … --population NAME
# --seed S` on the Bielefeld mean template pair (SHARED_DATA/bielefeld-mean, SHARED_DATA from the
# argument or $CRANIO_SHARED_DATA), saves each table under bench/out/<family>-quick-s<S>.txt (and
# the demo's folder with report.json beside it) and prints them. Families are reported
# separately: plane-waves is the warp family cranio was not tuned against.
#
# --paper (the paper's training size: 39 pairs, 56 skulls, 78 heads, 6 × 5 modes) is NOT
# available yet: `cranio demo` always builds with `BuildOptions::quick` (3 × 2 modes, no skull
# scans, fast registration), and its population gives one pair, one skull and one head per
# subject. `--subjects 78` would give 39 pairs but still 3 × 2 modes, so the script refuses
# rather than label such a run "paper". Missing: demo options for the build's modes and full
# (non-fast) registration, and a population with 56 skull and 78 head scans beside 39 pairs.
#
# The binary is $CRANIO_BIN, else target/release/cranio of the workspace (built here with
# `cargo build --release -p cranio-cli`, honouring $CARGO_TARGET_DIR).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
seed=1
paper=0
families="scattered-rbf articulated plane-waves"
shared="${CRANIO_SHARED_DATA:-}"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --paper) paper=1 ;;
    --seed) seed="$2"; shift ;;
    --families) families="$2"; shift ;;
    -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
    -*) echo "unknown option $1" >&2; exit 2 ;;
    *) shared="$1" ;;
  esac
  shift
done
if [[ -z "$shared" ]]; then
  echo "give the shared data folder as an argument or in \$CRANIO_SHARED_DATA" >&2
  exit 2
fi
template="$shared/bielefeld-mean"
for f in skull.off skin.off; do
  [[ -f "$template/$f" ]] || { echo "$template/$f: missing" >&2; exit 2; }
done
if [[ "$paper" == 1 ]]; then
  echo "--paper: cranio demo cannot build at the paper's size yet (see this script's header)" >&2
  exit 2
fi

if [[ -n "${CRANIO_BIN:-}" ]]; then
  cranio="$CRANIO_BIN"
else
  (cd "$root" && cargo build --release -p cranio-cli)
  cranio="${CARGO_TARGET_DIR:-$root/target}/release/cranio"
fi

out="$root/bench/out"
mkdir -p "$out"
size=quick
for family in $families; do
  name="$family-$size-s$seed"
  echo "== $family ($size, seed $seed) =="
  start=$(date +%s)
  "$cranio" demo --quick --out "$out/$name" \
    --template-skull "$template/skull.off" --template-skin "$template/skin.off" \
    --population "$family" --seed "$seed" | tee "$out/$name.txt"
  echo "($family: $(( $(date +%s) - start )) s)" | tee -a "$out/$name.txt"
done
for family in $families; do
  echo "== $family ($size, seed $seed) =="
  cat "$out/$family-$size-s$seed.txt"
done
