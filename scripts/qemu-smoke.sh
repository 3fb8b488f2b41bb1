#!/usr/bin/env bash
# Smoke run of the aarch64 (Raspberry Pi 4) binaries on this x86_64 machine under qemu-user:
#   1. every binary answers --help (safenav and standin must be there; the others are checked
#      when built);
#   2. `safenav nmpc solve` on tests/data/nmpc-small.json, literal and deployed: status solved
#      (and, if a native build is at hand, the same answer as it within 1e-6);
#   3. a fast-mode scenario (`safenav run --fast`: simulator, EKF, NMPC, watchdog, gate in one
#      process on simulated time) produces a report: no collision, mean path error < 0.2 m;
#   4. two aarch64 processes talking over iceoryx2 shared memory: the `standin` publisher
#      sends imu samples, `safenav echo imu -n 5` receives five.
#
#   scripts/qemu-smoke.sh [DIR]     (default target/aarch64-unknown-linux-gnu/release)
#
# Needs qemu-user-static (or qemu-user) and the aarch64 libc (libc6-arm64-cross, which
# gcc-aarch64-linux-gnu brings), found through -L /usr/aarch64-linux-gnu.
set -euo pipefail
cd "$(dirname "$0")/.."
DIR=${1:-target/aarch64-unknown-linux-gnu/release}
SYSROOT=/usr/aarch64-linux-gnu
QEMU=$(command -v qemu-aarch64-static || command -v qemu-aarch64 || true)
[ -n "$QEMU" ] || { echo "qemu-smoke: no qemu-aarch64(-static) (apt-get install qemu-user-static)" >&2; exit 1; }
[ -d "$SYSROOT/lib" ] || { echo "qemu-smoke: no $SYSROOT (apt-get install libc6-arm64-cross)" >&2; exit 1; }
export QEMU_LD_PREFIX=$SYSROOT
q() { "$QEMU" -L "$SYSROOT" "$@"; }

W=$(mktemp -d)
DOMAIN=qsmoke$$
PIDS=()
cleanup() {
  for p in "${PIDS[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$W"
  find /dev/shm /tmp/iceoryx2 -name "${DOMAIN}_*" -delete 2>/dev/null || true
}
trap cleanup EXIT
fail() { echo "qemu-smoke: FAIL: $*" >&2; exit 1; }
ok() { echo "ok   $*"; }

echo "qemu-smoke: $($QEMU --version | head -1), binaries from $DIR"

# 1. --help of each binary, and that it really is aarch64.
n=0
for b in safenav safenav-rplidar safenav-bno055 safenav-a121 safenav-ekf safenav-nmpc safenav-watchdog \
         safenav-base safenav-sim standin; do
  f=$DIR/$b
  if [ ! -x "$f" ]; then
    # CI cross-builds only what the smoke needs (safenav, standin); the rest is optional.
    case "$b" in safenav|standin) fail "$f is missing (scripts/cross-build.sh builds it)" ;; esac
    missing="${missing:-} $b"; continue
  fi
  file -b "$f" | grep -q 'ARM aarch64' || fail "$f is not an aarch64 executable: $(file -b "$f")"
  q "$f" --help > "$W/help.txt" 2>&1 || fail "$b --help exited $? under qemu: $(head -5 "$W/help.txt")"
  grep -q '^Usage:' "$W/help.txt" || fail "$b --help printed no usage: $(head -5 "$W/help.txt")"
  n=$((n + 1))
done
ok "--help of $n aarch64 binaries${missing:+ (not built, not checked:$missing)}"

# 2. One NMPC problem, both formulations.
for mode in literal deployed; do
  flag=; [ "$mode" = deployed ] && flag=--deployed
  start=$(date +%s%N)
  q "$DIR/safenav" nmpc solve --instance tests/data/nmpc-small.json $flag --json > "$W/solve-$mode.json" \
    || fail "nmpc solve ($mode) exited $?"
  ms=$(( ($(date +%s%N) - start) / 1000000 ))
  native=
  for n in target/release/safenav target/debug/safenav; do
    if [ -x "$n" ]; then
      "$n" nmpc solve --instance tests/data/nmpc-small.json $flag --json > "$W/native-$mode.json" && native=$n
      break
    fi
  done
  python3 - "$W/solve-$mode.json" "${native:+$W/native-$mode.json}" "$mode" "$ms" <<'EOF' || fail "nmpc solve ($mode)"
import json, sys
d = json.load(open(sys.argv[1]))
if d["status"] != "solved":
    sys.exit(f"status {d['status']}: {d.get('message')}")
note = ""
if sys.argv[2]:
    n = json.load(open(sys.argv[2]))
    worst = max(abs(a - b) for ra, rb in zip(d["X"] + d["U"], n["X"] + n["U"]) for a, b in zip(ra, rb))
    if worst > 1e-6:
        sys.exit(f"aarch64 answer differs from the native one by {worst}")
    note = f", same X and U as native (max diff {worst:.1e})"
print(f"ok   nmpc solve {sys.argv[3]}: solved in {d['iterations']} SQP iterations, "
      f"objective {d['objective']:.4f}, {float(sys.argv[4]):.0f} ms wall under qemu{note}")
EOF
done

# 3. Fast mode: the closed loop in one process, on simulated time. Exit 1 only says the goal
#    was not reached.
run_fast() { # CMD...: the report in $OUT.json; exit 0 or 1 (goal not reached) accepted
  local rc=0
  "$@" run --scenario straight --fast --headless --json --out "$OUT-dir" > "$OUT.json" 2> "$OUT.err" || rc=$?
  [ "$rc" -le 1 ] || fail "safenav run --fast exited $rc: $(tail -5 "$OUT.err")"
}
start=$(date +%s%N)
OUT=$W/run; run_fast q "$DIR/safenav"
wall_ms=$(( ($(date +%s%N) - start) / 1000000 ))
native=
for n in target/release/safenav target/debug/safenav; do
  if [ -x "$n" ]; then OUT=$W/native; run_fast "$n"; native=$W/native.json; break; fi
done
python3 - "$W/run.json" "$native" "$wall_ms" <<'EOF' || fail "fast-mode report"
import json, sys
d = json.load(open(sys.argv[1]))
if d["collisions"] != 0 or d["interrupted"]:
    sys.exit(f"collisions {d['collisions']}, interrupted {d['interrupted']}")
if d["path_error_m"]["mean"] > 0.2:
    sys.exit(f"mean path error {d['path_error_m']['mean']:.3f} m: the loop does not follow the path")
# Not compared for equality: the NMPC's SQP stops at a wall-clock limit (solver.time_limit_ms),
# so under emulation it iterates less and the run differs from the native one.
note = ""
if sys.argv[2]:
    n = json.load(open(sys.argv[2]))
    note = (f" (native: path error mean {n['path_error_m']['mean']:.4f} m, halts {n['halts']}, "
            f"stops {n['watchdog_stops']})")
print(f"ok   fast-mode straight: {float(sys.argv[3]) / 1000:.1f} s wall under qemu, no collision, "
      f"reached goal: {d['reached_goal']}, path error mean {d['path_error_m']['mean']:.4f} m, "
      f"halts {d['halts']}, stops {d['watchdog_stops']}{note}")
EOF

# 4. Two aarch64 processes over iceoryx2 shared memory.
export SAFENAV_DOMAIN=$DOMAIN
# qemu itself in the background, not the q function: $! of a backgrounded function is a
# subshell, and killing that left the qemu publisher running after the smoke.
"$QEMU" -L "$SYSROOT" "$DIR/standin" --name imu publish --topic imu --rate 50 > "$W/standin.out" 2> "$W/standin.err" &
PIDS+=($!)
if ! q "$DIR/safenav" echo imu -n 5 --timeout 20 --json > "$W/echo.out" 2> "$W/echo.err"; then
  echo "--- standin stderr"; tail -20 "$W/standin.err"; echo "--- echo stderr"; tail -20 "$W/echo.err"
  fail "iceoryx2 between two aarch64 processes under qemu-user: echo received $(grep -c . "$W/echo.out" || true) of 5 imu samples"
fi
got=$(grep -c '^{' "$W/echo.out" || true)
[ "$got" -ge 5 ] || fail "echo printed $got JSON samples, wanted 5"
ok "iceoryx2 under qemu: standin (aarch64) → safenav echo imu (aarch64), $got samples"
echo "qemu-smoke: all passed"
