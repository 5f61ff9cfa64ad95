#!/usr/bin/env bash
# Prints the Kinect v1 model's axial noise on a facing plane against Nguyen, Izadi and Lovell
# (2012), sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 m.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/khfarm-target}"
cargo test --release --lib kinect_noise_table -- --ignored --nocapture 2>/dev/null | grep '^|'
