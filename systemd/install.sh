#!/usr/bin/env bash
# Installs safenav on a systemd machine (the Pi), or into a staging root.
#
#   systemd/install.sh [--prefix /usr/local] [--bindir DIR] [--from DIR] [--root DIR]
#                      [--rplidar-serial S] [--a121-serial S]
#                      [--dry-run] [--no-enable] [--uninstall [--purge]]
#
# What it installs (paths under --root, if given):
#   BINDIR/safenav, BINDIR/safenav-{rplidar,bno055,a121,ekf,nmpc,watchdog,base}
#   /etc/systemd/system/safenav-*.service, safenav.target      (@BINDIR@ replaced)
#   /usr/lib/sysusers.d/safenav.conf, /usr/lib/tmpfiles.d/safenav.conf
#   /etc/udev/rules.d/99-safenav.rules
#   /etc/safenav/*.toml            (never overwrites a file the user edited)
#   /etc/safenav/keys/{command,safety}.key  (made once, root-only 0600; the nmpc, watchdog
#                                  and base units copy theirs into their runtime directory)
#   PREFIX/share/safenav/config/   (the shipped defaults, to tell edited config from ours)
#   PREFIX/share/doc/safenav/ARCHITECTURE.md
#   PREFIX/share/safenav/manifest  (everything above, so --uninstall removes exactly that)
# then creates the safenav user and /run/safenav (sysusers, tmpfiles), reloads systemd and
# udev and enables safenav.target.
#
# Every step compares before it acts: a second run changes nothing and says so. --dry-run
# prints each action and changes nothing. With --root nothing on the host is touched:
# no systemctl, udevadm, sysusers or tmpfiles (the target machine's systemd-sysusers and
# systemd-tmpfiles create the user and /run/safenav at boot from the installed files), and
# the target is enabled by the symlink `systemctl enable` would make.
set -euo pipefail

SRC=$(cd "$(dirname "$0")/.." && pwd)
BINARIES="safenav safenav-rplidar safenav-bno055 safenav-a121 safenav-ekf safenav-nmpc safenav-watchdog safenav-base"

usage() {
  cat <<'EOF'
Usage: systemd/install.sh [OPTIONS]

Installs the safenav binaries, systemd units, udev rules, sysusers/tmpfiles entries and
default configuration, creates the safenav user, reloads systemd and udev and enables
safenav.target. Idempotent: a second run changes nothing.

Options:
  --prefix DIR    installation prefix (default /usr/local)
  --bindir DIR    where the binaries go (default PREFIX/bin); the units' @BINDIR@
  --from DIR      take prebuilt binaries from DIR (e.g. target/aarch64-unknown-linux-gnu/release)
                  instead of running `cargo build --release`
  --root DIR      install into the staging root DIR; touches nothing on the host
                  (no systemctl, udevadm, systemd-sysusers, systemd-tmpfiles)
  --rplidar-serial S, --a121-serial S
                  the USB adapter's serial number for its udev rule (udevadm info -a -n
                  /dev/ttyUSB0 | grep '{serial}'); without, the rule matches any adapter
                  of that make (a warning says so)
  --dry-run       print every action, change nothing
  --no-enable     do not enable safenav.target
  --uninstall     remove everything a previous install put there (from its manifest);
                  configuration in /etc/safenav is kept if edited
  --purge         with --uninstall: remove /etc/safenav even if edited
  -h, --help      this text
EOF
}

PREFIX=/usr/local
BINDIR=
FROM=
ROOT=
DRY=0
ENABLE=1
UNINSTALL=0
PURGE=0
RPLIDAR_SERIAL=
A121_SERIAL=
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) PREFIX=${2:?--prefix needs a value}; shift 2 ;;
    --bindir) BINDIR=${2:?--bindir needs a value}; shift 2 ;;
    --from) FROM=${2:?--from needs a value}; shift 2 ;;
    --root) ROOT=${2:?--root needs a value}; shift 2 ;;
    --prefix=*) PREFIX=${1#*=}; shift ;;
    --bindir=*) BINDIR=${1#*=}; shift ;;
    --from=*) FROM=${1#*=}; shift ;;
    --root=*) ROOT=${1#*=}; shift ;;
    --rplidar-serial) RPLIDAR_SERIAL=${2:?--rplidar-serial needs a value}; shift 2 ;;
    --a121-serial) A121_SERIAL=${2:?--a121-serial needs a value}; shift 2 ;;
    --rplidar-serial=*) RPLIDAR_SERIAL=${1#*=}; shift ;;
    --a121-serial=*) A121_SERIAL=${1#*=}; shift ;;
    --dry-run) DRY=1; shift ;;
    --no-enable) ENABLE=0; shift ;;
    --uninstall) UNINSTALL=1; shift ;;
    --purge) PURGE=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ "$PURGE" = 1 ] && [ "$UNINSTALL" = 0 ] && { echo "install.sh: --purge needs --uninstall" >&2; exit 2; }
case "$PREFIX" in /*) ;; *) echo "install.sh: --prefix must be absolute" >&2; exit 2 ;; esac
BINDIR=${BINDIR:-$PREFIX/bin}
case "$BINDIR" in /*) ;; *) echo "install.sh: --bindir must be absolute" >&2; exit 2 ;; esac
# PREFIX and BINDIR go into the units (ExecStart=, Documentation=) through sed. A space, a
# '%' (a unit specifier), a quote, a backslash, or sed's '&' and '|' would not survive that
# literally: such a path is refused here, before anything is touched.
for opt in "--prefix=$PREFIX" "--bindir=$BINDIR"; do
  case "${opt#*=}" in
    *[!A-Za-z0-9._/+-]*)
      echo "install.sh: ${opt%%=*} '${opt#*=}' has a character a systemd unit cannot hold literally (allowed: letters, digits and . _ / + -)" >&2
      exit 2 ;;
  esac
done
# A serial number goes into a udev rule between quotes: letters, digits and . _ - only.
for opt in "--rplidar-serial=$RPLIDAR_SERIAL" "--a121-serial=$A121_SERIAL"; do
  case "${opt#*=}" in
    *[!A-Za-z0-9._-]*)
      echo "install.sh: ${opt%%=*} '${opt#*=}' is not a serial number (letters, digits and . _ - only)" >&2
      exit 2 ;;
  esac
done
if [ -n "$ROOT" ]; then
  [ -d "$ROOT" ] || { echo "install.sh: --root $ROOT is not a directory" >&2; exit 2; }
  ROOT=$(cd "$ROOT" && pwd)
  [ "$ROOT" = / ] && ROOT=
fi

UNITDIR=/etc/systemd/system
SYSUSERS=/usr/lib/sysusers.d/safenav.conf
TMPFILES=/usr/lib/tmpfiles.d/safenav.conf
RULES=/etc/udev/rules.d/99-safenav.rules
CONFDIR=/etc/safenav
SHARE=$PREFIX/share/safenav
DOCDIR=$PREFIX/share/doc/safenav
MANIFEST=$SHARE/manifest
WANTS=$UNITDIR/multi-user.target.wants/safenav.target

CHANGES=0
NEW_MANIFEST=()      # lines "f PATH" (file), "l PATH" (symlink), "d PATH" (dir we created), "u NAME" (user we created)
OLD_MANIFEST=()
UNITS_CHANGED=0
RULES_CHANGED=0
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

say() { printf '%s\n' "$*"; }
# A change: printed always, done unless --dry-run.
act() {
  CHANGES=$((CHANGES + 1))
  if [ "$DRY" = 1 ]; then say "would: $*"; else say "+ $*"; "$@"; fi
}
# Each record reaches the manifest on disk before what it names is made (once the manifest
# exists: see "manifest first" below), so an install that fails half-way leaves one that
# --uninstall follows.
MANIFEST_LIVE=0
# make_key FILE: 16 random bytes as 32 hex digits, readable by root only.
make_key() {
  ( umask 077 && od -An -tx1 -N16 /dev/urandom | tr -d ' \n' > "$1" && echo >> "$1" )
  chmod 600 "$1"
}
record() {
  NEW_MANIFEST+=("$1")
  if [ "$MANIFEST_LIVE" = 1 ] && ! grep -qxF -- "$1" "$ROOT$MANIFEST"; then
    printf '%s\n' "$1" >> "$ROOT$MANIFEST"
  fi
}
is_host() { [ -z "$ROOT" ]; }
systemd_running() { [ -d /run/systemd/system ]; }

# mkdir -p, recording each directory it creates, so --uninstall removes only those.
declare -A MADE=()   # directories made (or, in a dry run, that would be made)
make_dir() {
  local d=$1 missing=() p
  p=$d
  while [ ! -d "$ROOT$p" ] && [ -z "${MADE[$p]:-}" ]; do missing=("$p" "${missing[@]}"); p=$(dirname "$p"); done
  for p in "${missing[@]}"; do
    record "d $p"
    act mkdir -m 0755 "$ROOT$p"
    MADE[$p]=1
  done
}

# install_file SRC DEST MODE: copies when DEST is missing or differs (content or mode).
install_file() {
  local src=$1 dst=$2 mode=$3
  make_dir "$(dirname "$dst")"
  record "f $dst"
  if [ -f "$ROOT$dst" ] && cmp -s "$src" "$ROOT$dst" && [ "$(stat -c %a "$ROOT$dst")" = "$mode" ]; then
    say "unchanged $dst"
  else
    act install -m "$mode" "$src" "$ROOT$dst"
    case "$dst" in "$UNITDIR"/*) UNITS_CHANGED=1 ;; "$RULES") RULES_CHANGED=1 ;; esac
  fi
}

# --- the manifest of a previous install -------------------------------------------------
if [ -f "$ROOT$MANIFEST" ]; then
  mapfile -t OLD_MANIFEST < "$ROOT$MANIFEST"
fi

# --- uninstall ---------------------------------------------------------------------------
if [ "$UNINSTALL" = 1 ]; then
  if [ ${#OLD_MANIFEST[@]} -eq 0 ]; then
    say "nothing to do: no safenav install found ($ROOT$MANIFEST is missing)"
    exit 0
  fi
  if is_host && systemd_running; then
    if systemctl is-active --quiet safenav.target || systemctl is-enabled --quiet safenav.target 2>/dev/null; then
      act systemctl disable --now safenav.target
    fi
  fi
  user_created=0
  dirs=()
  for line in "${OLD_MANIFEST[@]}"; do
    kind=${line%% *}; path=${line#* }
    case "$kind" in
      f|l)
        if [ ! -e "$ROOT$path" ] && [ ! -L "$ROOT$path" ]; then continue; fi
        case "$path" in
          "$CONFDIR"/keys/*) ;;  # the keys are ours, made by install: they go
          "$CONFDIR"/*)
            dflt=$ROOT$SHARE/config/$(basename "$path")
            if [ "$PURGE" = 0 ] && ! { [ -f "$dflt" ] && cmp -s "$dflt" "$ROOT$path"; }; then
              say "keep $path (edited; --purge removes it)"
              continue
            fi ;;
        esac
        act rm -f "$ROOT$path" ;;
      d) dirs=("$path" "${dirs[@]}") ;;
      u) user_created=1 ;;
    esac
  done
  # Directories we created, deepest first, only when empty (kept config keeps its folder).
  mapfile -t dirs < <(printf '%s\n' "${dirs[@]}" | awk '{ print length($0) " " $0 }' | sort -rn | cut -d' ' -f2-)
  for d in "${dirs[@]}"; do
    [ -n "$d" ] || continue
    if [ -d "$ROOT$d" ] && [ -z "$(ls -A "$ROOT$d")" ]; then act rmdir "$ROOT$d"; fi
  done
  if is_host; then
    if [ "$user_created" = 1 ] && getent passwd safenav >/dev/null; then
      act userdel safenav
      if getent group safenav >/dev/null; then act groupdel safenav; fi
    fi
    if systemd_running; then act systemctl daemon-reload; fi
    if command -v udevadm >/dev/null && udevadm control --ping 2>/dev/null; then act udevadm control --reload; fi
  fi
  if [ "$DRY" = 1 ]; then say "dry run: $CHANGES actions, nothing changed"; else say "uninstalled ($CHANGES actions)"; fi
  exit 0
fi

# --- binaries ----------------------------------------------------------------------------
if [ -z "$FROM" ]; then
  FROM=$SRC/target/release
  if [ "$DRY" = 1 ]; then
    say "would: (cd $SRC && cargo build --release --workspace --bins)"
  else
    say "+ cargo build --release --workspace --bins"
    (cd "$SRC" && cargo build --release --workspace --bins)
  fi
fi
for b in $BINARIES; do
  if [ ! -x "$FROM/$b" ]; then
    echo "install.sh: $FROM/$b is missing (build first, or pass --from DIR)" >&2
    exit 1
  fi
done

# --- manifest first: it exists, with what earlier installs made, before the first copy ----
make_dir "$SHARE"
if [ "$DRY" = 0 ]; then
  if [ ! -f "$ROOT$MANIFEST" ]; then act install -m 644 /dev/null "$ROOT$MANIFEST"; fi
  MANIFEST_LIVE=1
  for line in "${NEW_MANIFEST[@]}" "f $MANIFEST"; do record "$line"; done
fi

for b in $BINARIES; do install_file "$FROM/$b" "$BINDIR/$b" 755; done

# --- units (@BINDIR@ and the doc path substituted), sysusers, tmpfiles, udev -------------
for f in "$SRC"/systemd/*.service "$SRC"/systemd/safenav.target; do
  sed -e "s|@BINDIR@|$BINDIR|g" -e "s|file:///usr/local/share/doc/safenav/|file://$DOCDIR/|g" \
    "$f" > "$TMP/$(basename "$f")"
  install_file "$TMP/$(basename "$f")" "$UNITDIR/$(basename "$f")" 644
done
install_file "$SRC/systemd/safenav.conf.sysusers" "$SYSUSERS" 644
install_file "$SRC/systemd/safenav.conf.tmpfiles" "$TMPFILES" 644
serial_match() { if [ -n "$1" ]; then printf ', ATTRS{serial}=="%s"' "$1"; fi; }
sed -e "s|@RPLIDAR_SERIAL@|$(serial_match "$RPLIDAR_SERIAL")|" -e "s|@A121_SERIAL@|$(serial_match "$A121_SERIAL")|" \
  "$SRC/systemd/99-safenav.rules" > "$TMP/99-safenav.rules"
for dev in rplidar a121; do
  var=$(echo "$dev" | tr a-z A-Z)_SERIAL
  if [ -z "${!var}" ]; then
    say "warning: the $dev's udev rule matches any adapter of its make; pass --$dev-serial to key it to yours"
  fi
done
install_file "$TMP/99-safenav.rules" "$RULES" 644
install_file "$SRC/ARCHITECTURE.md" "$DOCDIR/ARCHITECTURE.md" 644

# --- configuration: ours is replaced, the user's edits are kept ------------------------
for f in "$SRC"/config/*.toml; do
  name=$(basename "$f")
  etc=$CONFDIR/$name
  shipped=$SHARE/config/$name
  if [ -f "$ROOT$etc" ] && ! cmp -s "$f" "$ROOT$etc" \
      && ! { [ -f "$ROOT$shipped" ] && cmp -s "$ROOT$shipped" "$ROOT$etc"; }; then
    # Differs from both the new default and the one we installed last time: edited.
    say "keep $etc (edited; the shipped default is $shipped)"
    record "f $etc"
  else
    install_file "$f" "$etc" 644
  fi
  install_file "$f" "$shipped" 644
done

# --- control-topic keys: made once, root-only; systemd hands each unit its own ---------
KEYDIR=$CONFDIR/keys
make_dir "$KEYDIR"
if [ -d "$ROOT$KEYDIR" ] && [ "$(stat -c %a "$ROOT$KEYDIR")" != 700 ]; then act chmod 700 "$ROOT$KEYDIR"; fi
for k in command safety; do
  key=$KEYDIR/$k.key
  record "f $key"
  if [ -f "$ROOT$key" ]; then say "unchanged $key"; else act make_key "$ROOT$key"; fi
done

# --- user, runtime directory, reloads, enable ------------------------------------------
if is_host; then
  if getent passwd safenav >/dev/null; then
    say "unchanged user safenav"
  else
    if command -v systemd-sysusers >/dev/null; then
      act systemd-sysusers "$SYSUSERS"
    else
      getent group safenav >/dev/null || act groupadd --system safenav
      act useradd --system --gid safenav --groups dialout --no-create-home \
        --home-dir / --shell /usr/sbin/nologin --comment "safenav navigation stack" safenav
    fi
    record "u safenav"
  fi
  # Earlier runs' record that the user is ours survives later runs.
  for line in "${OLD_MANIFEST[@]}"; do [ "$line" = "u safenav" ] && record "u safenav"; done
  if [ -d /run/safenav/iceoryx2 ]; then say "unchanged /run/safenav/iceoryx2"; else
    act systemd-tmpfiles --create "$TMPFILES"
  fi
  if [ "$RULES_CHANGED" = 1 ] && command -v udevadm >/dev/null && udevadm control --ping 2>/dev/null; then
    act udevadm control --reload
    act udevadm trigger --subsystem-match=tty --action=add
  fi
  if [ "$UNITS_CHANGED" = 1 ] && systemd_running; then act systemctl daemon-reload; fi
  if [ "$ENABLE" = 1 ]; then
    if systemctl is-enabled --quiet safenav.target 2>/dev/null; then say "unchanged: safenav.target enabled"; else
      act systemctl enable safenav.target
    fi
    record "l $WANTS"
  fi
else
  say "skip (staging root): user safenav and /run/safenav are made at boot by systemd-sysusers and systemd-tmpfiles"
  if [ "$ENABLE" = 1 ]; then
    make_dir "$(dirname "$WANTS")"
    if [ -L "$ROOT$WANTS" ] && [ "$(readlink "$ROOT$WANTS")" = "$UNITDIR/safenav.target" ]; then
      say "unchanged $WANTS"
    else
      act ln -sfn "$UNITDIR/safenav.target" "$ROOT$WANTS"
    fi
    record "l $WANTS"
  fi
fi

# --- manifest: this run's records plus the directories earlier runs created ------------
for line in "${OLD_MANIFEST[@]}"; do case "$line" in "d "*) record "$line" ;; esac; done
make_dir "$SHARE"
printf '%s\n' "${NEW_MANIFEST[@]}" "f $MANIFEST" | sort -u > "$TMP/manifest"
if [ -f "$ROOT$MANIFEST" ] && cmp -s "$TMP/manifest" "$ROOT$MANIFEST"; then
  say "unchanged $MANIFEST"
else
  act install -m 644 "$TMP/manifest" "$ROOT$MANIFEST"
fi

if [ "$DRY" = 1 ]; then
  say "dry run: $CHANGES actions, nothing changed"
elif [ "$CHANGES" = 0 ]; then
  say "nothing to do: safenav is installed and up to date"
else
  say "installed ($CHANGES changes)"
fi
