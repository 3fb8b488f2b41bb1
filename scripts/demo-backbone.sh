#!/usr/bin/env bash
# Runs the backbone end to end until the simulator and the real services exist:
# a 100 Hz sensor stand-in feeding a chain of relay processes (sensor → estimate →
# command → applied motion) over iceoryx2, then `safenav topics` and `safenav latency`
# against that live traffic. Everything runs in its own iceoryx2 domain and is stopped
# (SIGTERM) at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
duration="${1:-5}"

cargo build --release --workspace --bins
bin=target/release
export SAFENAV_DOMAIN="demo$$"
export SAFENAV_LOG=warn

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT INT TERM

"$bin/standin" relay --from imu --to state & pids+=($!)
"$bin/standin" relay --from state --to command & pids+=($!)
"$bin/standin" relay --from command --to applied & pids+=($!)
"$bin/standin" publish --topic imu --rate 100 & pids+=($!)

# Wait until the chain delivers, then look at it.
"$bin/safenav" echo applied --count 1 --json --timeout 10 > /dev/null
echo "== safenav topics (domain $SAFENAV_DOMAIN)"
"$bin/safenav" topics --window 1
echo
echo "== safenav latency --duration $duration"
"$bin/safenav" latency --duration "$duration"
