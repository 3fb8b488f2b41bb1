#!/usr/bin/env bash
# Long-mode fuzzing: every decoder and config property test at SAFENAV_FUZZ_CASES cases
# (default 1000000), in the release profile, one test at a time, with the cases each ran and
# the time it took.
#
#   scripts/fuzz-long.sh                      # 10^6 cases, every suite
#   scripts/fuzz-long.sh 100000 a121 config   # 10^5 cases, two suites
#
# Suites: rplidar, bno055, a121 (the wire-protocol decoders), config (every service's config
# type and the scenario). CI runs the same properties at their short counts (cargo test).
# Exit status: 0 when every property passed, 1 otherwise (the failing ones are listed).
set -euo pipefail
cd "$(dirname "$0")/.."

cases=${1:-1000000}
shift || true
suites=("$@")
[ ${#suites[@]} -gt 0 ] || suites=(rplidar bno055 a121 config)

declare -A target=(
  [rplidar]="-p safenav-rplidar --test properties"
  [bno055]="-p safenav-bno055 --test properties"
  [a121]="-p safenav-a121 --test properties"
  [config]="-p safenav-tests --test config"
)

export SAFENAV_FUZZ_CASES=$cases
log=$(mktemp -d "${TMPDIR:-/tmp}/fuzz-long.XXXXXX")
failed=()
printf '%-8s %-52s %10s %9s\n' suite property cases seconds
for suite in "${suites[@]}"; do
  t=${target[$suite]:?unknown suite $suite (rplidar, bno055, a121, config)}
  # shellcheck disable=SC2086
  cargo test --release -q $t --no-run 2>"$log/build-$suite.err" || { cat "$log/build-$suite.err"; exit 1; }
  # shellcheck disable=SC2086
  names=$(cargo test --release -q $t -- --list 2>/dev/null | sed -n 's/: test$//p')
  for name in $names; do
    start=$(date +%s.%N)
    # shellcheck disable=SC2086
    if cargo test --release -q $t -- --exact "$name" --nocapture --test-threads 1 >"$log/$suite-$name.out" 2>&1; then
      status=""
    else
      status=" FAILED"
      failed+=("$suite $name ($log/$suite-$name.out)")
    fi
    end=$(date +%s.%N)
    # Only the fuzz properties say how many cases they ran; plain tests are not listed.
    n=$(sed -n "s/^SAFENAV_FUZZ_CASES: \([0-9]*\) cases$/\1/p" "$log/$suite-$name.out" | head -1)
    [ -n "$n" ] || { [ -z "$status" ] && continue; n="-"; }
    printf '%-8s %-52s %10s %9.1f%s\n' "$suite" "$name" "$n" "$(awk "BEGIN { print $end - $start }")" "$status"
  done
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "failed:"
  printf '  %s\n' "${failed[@]}"
  exit 1
fi
echo "all passed (outputs in $log)"
