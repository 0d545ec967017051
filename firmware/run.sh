#!/usr/bin/env bash
# The core as firmware: build the golden firmware (release, thumbv7em-none-eabihf), run it
# under QEMU's mps2-an386 (Cortex-M4) with semihosting, and diff its output against
# fixtures/golden/expected.txt (the host's results, checked by acv-core/tests/firmware_golden.rs).
# Prints the firmware's .text size and stack high-water mark.
# Exits non-zero on any difference, a failed case, a crash or a timeout.
#
# Works from a fresh clone; installs what it lacks (rustup target; qemu-system-arm and binutils
# through apt-get, as root or with sudo). Environment: FIRMWARE_TIMEOUT (seconds, default 300).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
target=thumbv7em-none-eabihf
timeout_s="${FIRMWARE_TIMEOUT:-300}"
# The firmware's own target dir (gitignored), whatever the caller's CARGO_TARGET_DIR.
export CARGO_TARGET_DIR="$here/target"

# --- tools -------------------------------------------------------------------------------------
missing=()
command -v qemu-system-arm >/dev/null 2>&1 || missing+=(qemu-system-arm)
command -v readelf >/dev/null 2>&1 || missing+=(binutils)
command -v timeout >/dev/null 2>&1 || missing+=(coreutils)
if ((${#missing[@]})); then
    echo "firmware: installing ${missing[*]}"
    sudo=""
    [ "$(id -u)" = 0 ] || sudo="sudo"
    export DEBIAN_FRONTEND=noninteractive
    $sudo apt-get update -qq
    $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
if ! rustup target list --installed | grep -qx "$target"; then
    rustup target add "$target"
fi

# --- the math crates must be the same versions on both sides ------------------------------------
# The host test resolves through the workspace's Cargo.lock, the firmware through its own.
lock_version() { # lockfile crate -> version(s)
    awk -v n="$2" '$0 == "name = \"" n "\"" { getline; gsub(/version = |"/, ""); print }' "$1" | sort -u | tr '\n' ' '
}
for crate in nalgebra simba libm num-traits num-complex; do
    host_v="$(lock_version "$root/Cargo.lock" "$crate")"
    fw_v="$(lock_version "$here/Cargo.lock" "$crate")"
    if [ "$host_v" != "$fw_v" ]; then
        echo "FAIL: $crate is '$host_v' in Cargo.lock but '$fw_v' in firmware/Cargo.lock;" \
            "align them (cargo update --manifest-path firmware/Cargo.toml -p $crate --precise VERSION)" >&2
        exit 1
    fi
done

# --- builds ------------------------------------------------------------------------------------
echo "firmware: cargo build --release (firmware/)"
(cd "$here" && cargo build --release)
elf="$CARGO_TARGET_DIR/$target/release/acv-firmware"

# --- run under QEMU ----------------------------------------------------------------------------
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
echo "firmware: qemu-system-arm -machine mps2-an386 -cpu cortex-m4 (timeout ${timeout_s}s)"
set +e
timeout "$timeout_s" qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic \
    -semihosting-config enable=on,target=native -kernel "$elf" \
    </dev/null >"$work/out" 2>"$work/err"
rc=$?
set -e

fail=0
grep -v '^#' "$work/out" >"$work/golden" || true
if ! diff -u --label fixtures/golden/expected.txt --label firmware "$root/fixtures/golden/expected.txt" "$work/golden"; then
    echo "FAIL: the firmware's results differ from the host's (diff above: - host, + firmware)"
    fail=1
fi
grep '^#' "$work/out" || true
if [ "$rc" = 124 ]; then
    echo "FAIL: the firmware did not finish within ${timeout_s}s"
    fail=1
elif [ "$rc" != 0 ]; then
    echo "FAIL: the firmware exited with status $rc"
    fail=1
fi
if [ -s "$work/err" ]; then
    echo "qemu stderr:"
    cat "$work/err"
fi

# --- numbers -----------------------------------------------------------------------------------
text_hex="$(readelf -S -W "$elf" | awk '{ for (i = 1; i <= NF; i++) if ($i == ".text") print $(i + 4) }')"
text_bytes=$((16#${text_hex:-0}))
stack_bytes="$(awk '$1 == "#" && $2 == "stack_high_water_bytes" { print $3 }' "$work/out")"
lines="$(wc -l <"$work/golden")"
echo "firmware: .text ${text_bytes} bytes; stack high-water mark ${stack_bytes:-unknown} bytes" \
    "(release, opt-level \"s\", $target on qemu mps2-an386)"
if [ "$fail" = 0 ]; then
    echo "firmware: PASS, ${lines} golden lines bit-identical to the host's"
else
    echo "firmware: FAIL"
fi
exit "$fail"
