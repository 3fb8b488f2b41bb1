#!/usr/bin/env bash
# The main job: builds the release binaries and runs the whole stack on the simulator
# (`safenav run`), every part its own process, then prints the report; the run folder
# (report.json, report.md, logs, per-run configs) lands in runs/. Arguments go to
# `safenav run`, e.g. --scenario straight, --timeout 120, --json, --headless.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace --bins
# The report includes the EKF's Monte-Carlo consistency test (20 fast runs, ~10 s).
export SAFENAV_CONSISTENCY_RUNS="${SAFENAV_CONSISTENCY_RUNS:-20}"
exec target/release/safenav run "$@"
