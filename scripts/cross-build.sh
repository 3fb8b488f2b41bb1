#!/usr/bin/env bash
# Cross-builds the workspace's binaries for the Raspberry Pi 4 (aarch64-unknown-linux-gnu)
# into the shared target/ (target/aarch64-unknown-linux-gnu/<profile>/), linked by Debian's
# gcc-aarch64-linux-gnu, and prints them with `file`.
#
#   scripts/cross-build.sh [--profile release|ci] [--bin NAME]... [-- CARGO ARGS]
#
# --profile ci is the dev profile at opt-level 1 without debug info (CI uses it: much faster
# to build than release, fast enough to run under qemu-user). Default: release, which is what
# systemd/install.sh --from target/aarch64-unknown-linux-gnu/release installs on the Pi.
# Needs: rustup, gcc-aarch64-linux-gnu (apt-get install gcc-aarch64-linux-gnu).
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET=aarch64-unknown-linux-gnu
PROFILE=release
BINS=()
EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --profile) PROFILE=${2:?}; shift 2 ;;
    --bin) BINS+=("--bin" "${2:?}"); shift 2 ;;
    --) shift; EXTRA=("$@"); break ;;
    -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "cross-build.sh: unknown option $1" >&2; exit 2 ;;
  esac
done

if ! rustup target list --installed | grep -qx "$TARGET"; then
  echo "+ rustup target add $TARGET"
  rustup target add "$TARGET"
fi
LINKER=aarch64-linux-gnu-gcc
command -v "$LINKER" >/dev/null || {
  echo "cross-build.sh: $LINKER not found (apt-get install gcc-aarch64-linux-gnu)" >&2
  exit 1
}
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=$LINKER
# crates that build C (none today) would use the cross compiler too.
export CC_aarch64_unknown_linux_gnu=$LINKER

case "$PROFILE" in
  release) PROFILE_ARGS=(--release); OUT=release ;;
  ci)
    # The dev profile, tuned: optimised enough for qemu-user, no debug info to link.
    export CARGO_PROFILE_DEV_OPT_LEVEL=1 CARGO_PROFILE_DEV_DEBUG=0
    PROFILE_ARGS=(); OUT=debug ;;
  *) echo "cross-build.sh: --profile release|ci" >&2; exit 2 ;;
esac
[ ${#BINS[@]} -gt 0 ] || BINS=(--bins)

start=$(date +%s)
echo "+ cargo build --target $TARGET ${PROFILE_ARGS[*]} --workspace ${BINS[*]} ${EXTRA[*]}"
cargo build --target "$TARGET" "${PROFILE_ARGS[@]}" --workspace "${BINS[@]}" "${EXTRA[@]}"
echo "cross-build: $(( $(date +%s) - start )) s (profile $PROFILE)"

dir=target/$TARGET/$OUT
for f in "$dir"/*; do
  [ -f "$f" ] && [ -x "$f" ] || continue
  if command -v file >/dev/null; then file "$f"; else echo "$f"; fi
done
