#!/usr/bin/env bash
# Runs what exists of the stack end to end, until the simulator and the remaining services
# exist: the real watchdog and base, stand-ins for the sensors (100 Hz IMU, 10 Hz LiDAR and
# radar), the EKF and the NMPC (98 ms). It shows the topics and their latency, then kills
# the NMPC stand-in with SIGKILL and shows the watchdog's verdict and the zero the base
# applied. Everything runs in its own iceoryx2 domain and is stopped (SIGTERM) at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
duration="${1:-3}"

cargo build --release --workspace --bins
bin=target/release
export SAFENAV_DOMAIN="demo$$"
export SAFENAV_LOG=warn
logs=$(mktemp -d)

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT INT TERM

"$bin/safenav-watchdog" 2> "$logs/watchdog.log" & pids+=($!)
"$bin/safenav-base" 2> "$logs/base.log" & pids+=($!)
"$bin/standin" --name imu publish --topic imu --rate 100 & pids+=($!)
# 98 ms: the NMPC stand-in relays each estimate, and must stay inside the 100 ms deadline.
"$bin/standin" --name lidar publish --topic lidar --rate 10.2 & pids+=($!)
"$bin/standin" --name radar publish --topic radar --rate 10 & pids+=($!)
"$bin/standin" --name ekf relay --from lidar --to state & pids+=($!)
"$bin/standin" --name nmpc relay --from state --to command & nmpc=$!; pids+=($nmpc)

echo "== waiting for the watchdog to allow motion"
until "$bin/safenav" echo safety --count 1 --json --timeout 5 | grep -q '"mode":"Run"'; do sleep 0.2; done
echo "== safenav topics (domain $SAFENAV_DOMAIN)"
"$bin/safenav" topics --window 1
echo
echo "== safenav latency --duration $duration"
"$bin/safenav" latency --duration "$duration"
echo
echo "== SIGKILL of the NMPC stand-in (pid $nmpc)"
kill -KILL "$nmpc"
sleep 0.5
echo "watchdog verdict:"; "$bin/safenav" echo safety --count 1 --json --timeout 2
echo "base applied:";     "$bin/safenav" echo applied --count 1 --json --timeout 2
echo
echo "== watchdog log"; cat "$logs/watchdog.log"
