#!/usr/bin/env bash
# Accuracy on Bielefeld-template populations, one table per population family (issue #28).
#
#   bench/bielefeld_populations.sh [--size quick|issue|paper] [--seed S] [--families "NAME …"]
#                                  [--demo-args "ARGS" --tag T] [SHARED_DATA]
#
# For each family (`cranio demo --population`: scattered-rbf, articulated, plane-waves by
# default) runs `cranio demo` on the Bielefeld mean template pair (SHARED_DATA/bielefeld-mean,
# SHARED_DATA from the argument or $CRANIO_SHARED_DATA) at one size, saves each table under
# bench/out/<family>-<size>-s<S>.txt (and the demo's folder with report.json beside it) and
# prints them. Families are reported separately: plane-waves is the warp family cranio was not
# tuned against. Sizes:
#   quick  `--quick`: 8 subjects with a pair, a skull and a head scan each, 8 held out; 3 × 2
#          modes, fast registrations (minutes).
#   issue  issue #28's setting: 12 pairs + 16 skull scans + 16 head scans (one kind of scan per
#          training subject), 20 held out; 3 × 2 modes, full registrations.
#   paper  the paper's training size: 39 pairs, 17 more skull scans (56 skulls) and 39 head
#          scans (78 heads), 20 held out; 6 × 5 modes (2,049 samples), full registrations
#          (hours on two cores).
# --demo-args adds options to every `cranio demo` (an ablation, e.g. "--ignore-head-scans"),
# --tag T names its outputs <family>-<size>-T-s<S>.
#
# The binary is $CRANIO_BIN, else target/release/cranio of the workspace (built here with
# `cargo build --release -p cranio-cli`, honouring $CARGO_TARGET_DIR).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
seed=1
size=quick
demo_args=""
tag=""
families="scattered-rbf articulated plane-waves"
shared="${CRANIO_SHARED_DATA:-}"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --size) size="$2"; shift ;;
    --demo-args) demo_args="$2"; shift ;;
    --tag) tag="-$2"; shift ;;
    --paper) size=paper ;;
    --seed) seed="$2"; shift ;;
    --families) families="$2"; shift ;;
    -h|--help) sed -n '2,26p' "$0"; exit 0 ;;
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
case "$size" in
  quick) size_args=(--quick) ;;
  issue) size_args=(--pairs 12 --skull-scans 16 --head-scans 16 --held-out 20 --full-registration) ;;
  paper) size_args=(--pairs 39 --skull-scans 17 --head-scans 39 --held-out 20
                    --skull-modes 6 --fstt-modes 5 --full-registration) ;;
  *) echo "--size: quick, issue or paper, not $size" >&2; exit 2 ;;
esac

if [[ -n "${CRANIO_BIN:-}" ]]; then
  cranio="$CRANIO_BIN"
else
  (cd "$root" && cargo build --release -p cranio-cli)
  cranio="${CARGO_TARGET_DIR:-$root/target}/release/cranio"
fi

out="$root/bench/out"
mkdir -p "$out"
for family in $families; do
  name="$family-$size$tag-s$seed"
  echo "== $family ($size, seed $seed) =="
  start=$(date +%s)
  # shellcheck disable=SC2086 # demo_args is a list of options
  "$cranio" demo "${size_args[@]}" $demo_args --out "$out/$name" \
    --template-skull "$template/skull.off" --template-skin "$template/skin.off" \
    --population "$family" --seed "$seed" | tee "$out/$name.txt"
  echo "($family: $(( $(date +%s) - start )) s)" | tee -a "$out/$name.txt"
done
for family in $families; do
  echo "== $family ($size, seed $seed) =="
  cat "$out/$family-$size$tag-s$seed.txt"
done
