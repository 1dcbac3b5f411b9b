#!/usr/bin/env bash
# cranio view latency in headless Chromium (SwiftShader): per slider move, input event → end of
# the frame showing the new positions, beside the server's Eq. 5 time, on random models of the
# authors' vertex counts. Not run by CI (the 64 × 32 model holds a 2.3 GB core).
# Needs Debian's chromium and chromium-driver.
# Usage: bench/view_latency.sh [--sizes 7x4,64x32] [--query antialias=0]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo bench -p cranio-cli --bench view_latency -- "$@"
