#!/usr/bin/env bash
# Runs acv-linux's device tests against real kernel drivers inside a throw-away VM.
#
#   bash acv-linux/vm/run.sh                 # build the test binaries, boot once, run them, exit with
#                                            # the first failing status (0 when all pass)
#   bash acv-linux/vm/run.sh BINARY [ARGS]   # run any statically known test binary in the guest instead
#
# The default run is two test binaries in one boot: acv-linux's `vm` (the adapters against vivid
# instance 0, hid-cp2112's GPIO and I2C) and the host tool's `hil` (the `acv` binary, shipped too,
# measuring through vivid instance 1, whose HDMI output is looped to its HDMI input).
#
# The guest is Debian's stock amd64 kernel (fetched with `apt-get download`, resolved at run time
# because Debian drops old ABIs) booted by qemu-system-x86_64 under TCG, with an initramfs made of
# busybox-static, the module closure of vivid (camera), uhid + hid-cp2112 (GPIO and I2C through the
# CP2112 emulator in tests/support/cp2112.rs), i2c-dev, and the binaries with their shared libraries.
# The binaries' stdout/stderr go to a second serial port (a file on the host), which is printed when
# the guest powers off; the script exits with the first nonzero exit status (99 when the guest never
# reported one, e.g. a kernel panic or the wall-clock limit ACV_VM_TIMEOUT_S, default 600 s).
#
# Downloads and the extracted kernel are cached in $ACV_VM_CACHE (default: $CARGO_TARGET_DIR/vm-cache
# or target/vm-cache). Needs: qemu-system-x86 busybox-static cpio kmod xz-utils binutils; installs them with
# apt-get when run as root and they are missing, and fails loudly otherwise.
set -euo pipefail
export LC_ALL=C

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
target_dir="${CARGO_TARGET_DIR:-$repo/target}"
cache="${ACV_VM_CACHE:-$target_dir/vm-cache}"
timeout_s="${ACV_VM_TIMEOUT_S:-600}"
mkdir -p "$cache"

die() { printf 'acv-linux/vm: error: %s\n' "$*" >&2; exit 2; }
log() { printf 'acv-linux/vm: %s\n' "$*" >&2; }

# --- host tools -------------------------------------------------------------------------------
need=()
command -v qemu-system-x86_64 >/dev/null 2>&1 || need+=(qemu-system-x86)
[ -x /bin/busybox ] && /bin/busybox --list >/dev/null 2>&1 || need+=(busybox-static)
command -v cpio >/dev/null 2>&1 || need+=(cpio)
command -v depmod >/dev/null 2>&1 && command -v modprobe >/dev/null 2>&1 || need+=(kmod)
command -v xz >/dev/null 2>&1 || need+=(xz-utils)
command -v strip >/dev/null 2>&1 || need+=(binutils)
command -v dpkg-deb >/dev/null 2>&1 || die "dpkg-deb not found: this harness needs a Debian-based host"
apt_updated=0
apt_update() { [ "$apt_updated" = 1 ] || { apt-get update -qq; apt_updated=1; }; }
if [ ${#need[@]} -gt 0 ]; then
  [ "$(id -u)" = 0 ] || die "missing host packages (${need[*]}); install them or run as root"
  log "installing ${need[*]}"
  apt_update
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
file_is_static() { ! grep -q 'ld-linux' <(ldd "$1" 2>&1); }
file_is_static /bin/busybox || die "/bin/busybox is not statically linked (install busybox-static)"

# --- the guest kernel ------------------------------------------------------------------------
resolve_kpkg() { apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/^ *Depends: \(linux-image-[0-9].*\)$/\1/p' | head -1; }
kpkg="$(resolve_kpkg)"
# A package list that is missing or old may name an ABI Debian no longer serves: refresh it
# before any download (cached kernels need no network).
if [ -z "$kpkg" ] || [ ! -f "$cache/kroot-${kpkg#linux-image-}/.complete" ]; then
  apt_update
  kpkg="$(resolve_kpkg)"
fi
[ -n "$kpkg" ] || die "cannot resolve the kernel package behind linux-image-amd64 (apt-cache depends)"
kver="${kpkg#linux-image-}"
kroot="$cache/kroot-$kver"
if [ ! -f "$kroot/.complete" ]; then
  rm -rf "$kroot" "$cache"/*.deb
  log "downloading $kpkg"
  (cd "$cache" && apt-get download -q "$kpkg" 2>&1 | grep -v '^W: Download is performed unsandboxed' >&2 || true)
  deb="$(ls "$cache"/"$kpkg"_*.deb 2>/dev/null | head -1)"
  [ -n "$deb" ] || die "apt-get download $kpkg produced no .deb in $cache"
  mkdir -p "$kroot"
  dpkg-deb -x "$deb" "$kroot"
  depmod -b "$kroot" "$kver"
  rm -f "$deb"
  touch "$kroot/.complete"
fi
bzimage="$kroot/boot/vmlinuz-$kver"
[ -f "$bzimage" ] || die "no $bzimage in the kernel package"

# The ELF vmlinux inside the bzImage boots ~3 s faster under TCG (PVH entry, no decompression).
kernel="$cache/vmlinux-$kver"
if [ ! -s "$kernel" ]; then
  off="$(grep -obUaP '\xfd7zXZ\x00' "$bzimage" | head -1 | cut -d: -f1 || true)"
  # (xz stops after the first stream; tail then dies of SIGPIPE, which pipefail must not see.)
  if [ -n "$off" ] && { tail -c +"$((off + 1))" "$bzimage" || true; } | xz -dc --single-stream >"$kernel.tmp" 2>/dev/null \
     && [ "$(head -c 4 "$kernel.tmp" | od -An -tx1 | tr -d ' ')" = 7f454c46 ]; then
    mv "$kernel.tmp" "$kernel"
  else
    rm -f "$kernel.tmp"; log "no xz-compressed ELF in the bzImage; booting the bzImage itself"
    cp "$bzimage" "$kernel"
  fi
fi

# --- the test binaries ---------------------------------------------------------------------------
# progs: "BINARY<TAB>ARGS" lines, run in this order in one guest.
progs=()
acv_bin=""
if [ $# -gt 0 ]; then
  [ -x "$1" ] || die "test binary $1 is not executable"
  bin1="$1"; shift
  progs+=("$bin1"$'\t'"$*")
else
  command -v cargo >/dev/null 2>&1 || die "cargo not found"
  log "building the vm and hil test binaries and acv"
  # --workspace: the same feature set as `cargo test --workspace`, so after it (as in CI) nothing
  # is rebuilt.
  json="$(cd "$repo" && cargo test --workspace --no-run --message-format=json 2>/dev/null \
        | grep '"reason":"compiler-artifact"' || true)"
  exe() { sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | tail -1; }
  vm_bin="$(grep 'acv-linux' <<<"$json" | grep '"kind":\["test"\]' | grep '"name":"vm"' | exe || true)"
  hil_bin="$(grep '"kind":\["test"\]' <<<"$json" | grep '"name":"hil"' | exe || true)"
  acv_bin="$(grep '"kind":\["bin"\]' <<<"$json" | grep '"name":"acv"' | grep '"test":false' | exe || true)"
  if [ -z "$vm_bin" ] || [ -z "$hil_bin" ] || [ -z "$acv_bin" ]; then
    (cd "$repo" && cargo test --workspace --no-run) >&2; die "building the vm / hil tests or acv failed"
  fi
  # The device tests are #[ignore]d on the host (no devices there); in the guest they are the point.
  progs+=("$vm_bin"$'\t'"--ignored --test-threads=1 --nocapture")
  progs+=("$hil_bin"$'\t'"--ignored --exact acv_run_measures_a_moving_artefact_through_the_kernel_drivers --nocapture")
fi

# --- initramfs -------------------------------------------------------------------------------
work="$(mktemp -d "${TMPDIR:-/tmp}/acv-vm.XXXXXX")"
trap 'rm -rf "$work"' EXIT
root="$work/root"
mkdir -p "$root"/{bin,dev,proc,sys,tmp,mods,acv}
cp /bin/busybox "$root/bin/busybox"

# Module closure, in load order, with parameters.
: >"$root/mods/load"
add_module() { # NAME [PARAMS...]
  local name="$1"; shift
  local line path
  while read -r line; do
    case "$line" in
      insmod\ *) path="${line#insmod }"; path="${path%% *}" ;;
      builtin\ *) continue ;;
      *) die "unexpected modprobe output for $name: $line" ;;
    esac
    local base; base="$(basename "$path")"
    grep -q "^$base\( \|$\)" "$root/mods/load" && continue
    cp "$path" "$root/mods/$base"
    if [ "$(basename "$path" .ko)" = "$(echo "$name" | tr - _)" ] || [ "$(basename "$path" .ko)" = "$name" ]; then
      echo "$base $*" >>"$root/mods/load"
    else
      echo "$base" >>"$root/mods/load"
    fi
  done < <(modprobe -d "$kroot" -S "$kver" --show-depends "$name" 2>&1 || echo "error $name")
}
# Instance 0: a capture node (the adapter tests). Instance 1: one HDMI input, one HDMI output, no
# crop/compose/scale, so that its output can be looped to its capture (the HIL test).
add_module vivid n_devs=2 node_types=0x1,0x101 num_inputs=4,1 input_types=0xe4,0x3 \
  num_outputs=2,1 output_types=0x2,0x1 ccs_cap_mode=-1,0 ccs_out_mode=-1,0
add_module uhid
add_module hid-cp2112
add_module i2c-dev

cat >"$root/init" <<'EOF'
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
mount -t tmpfs tmp /tmp
stty raw -echo </dev/ttyS1 2>/dev/null
while read -r mod params; do
  insmod "/mods/$mod" $params || echo "acv-vm: insmod $mod failed" >/dev/ttyS1
done </mods/load
export RUST_BACKTRACE=1
[ -x /acv/acv ] && export ACV_BIN=/acv/acv
[ -d /acv/hil-frames ] && export ACV_HIL_FRAMES=/acv/hil-frames
cd /acv
rc=0
for n in $(cat /acv/progs); do
  echo "--- acv-vm: test$n $(cat /acv/args$n) ---" >/dev/ttyS1
  ./test$n $(cat /acv/args$n) >/dev/ttyS1 2>&1
  r=$?
  [ "$r" != 0 ] && [ "$rc" = 0 ] && rc=$r
done
if [ "$rc" != 0 ]; then
  echo "--- guest dmesg (tail) ---" >/dev/ttyS1
  dmesg | tail -n 60 >/dev/ttyS1
fi
echo "ACV_VM_EXIT=$rc" >/dev/ttyS1
sync
poweroff -f
EOF
chmod +x "$root/init"
(cd "$root" && find . | cpio -o -H newc --quiet) >"$work/initrd"

# Second archive: the test binaries (and acv) with their shared libraries at their absolute paths.
prog="$work/prog"
mkdir -p "$prog/acv"
all_bins=()
: >"$prog/acv/progs"
# Debug info is most of a test binary (130 MB for `hil` and `acv`): stripped copies keep the
# initramfs, unpacked into the guest's RAM, small.
ship() { # SRC DEST
  strip --strip-debug -o "$2" "$1"
}
i=0
for p in "${progs[@]}"; do
  i=$((i + 1))
  ship "${p%%$'\t'*}" "$prog/acv/test$i"
  printf '%s' "${p#*$'\t'}" >"$prog/acv/args$i"
  echo "$i" >>"$prog/acv/progs"
  all_bins+=("${p%%$'\t'*}")
done
if [ -n "$acv_bin" ]; then ship "$acv_bin" "$prog/acv/acv"; all_bins+=("$acv_bin"); fi
# The HIL scene's frames, rendered here by acv-sim (a minute under TCG, a second on the host).
if [ -n "${hil_bin:-}" ]; then
  ACV_HIL_FRAMES_OUT="$prog/acv/hil-frames" "$hil_bin" --ignored --exact hil_write_scene_frames -q >/dev/null \
    || die "rendering the HIL frames failed"
fi
while read -r lib; do
  [ -n "$lib" ] || continue
  mkdir -p "$prog$(dirname "$lib")"
  cp -L "$lib" "$prog$lib"
done < <(for b in "${all_bins[@]}"; do ldd "$b"; done | grep -oE '/[^ ]+' | sort -u)
(cd "$prog" && find . | cpio -o -H newc --quiet) >>"$work/initrd"

# --- boot ------------------------------------------------------------------------------------
accel="tcg,thread=multi"
# KVM only where it is real hardware virtualisation (a paravirtual kvm_pvm hangs the stock kernel).
if [ -w /dev/kvm ] && grep -qE '\b(vmx|svm)\b' /proc/cpuinfo && [ ! -d /sys/module/kvm_pvm ]; then accel=kvm; fi
log "booting $kver under ${accel%%,*} with ${#progs[@]} test binaries"
start=$(date +%s.%N)
set +e
timeout --foreground "$timeout_s" qemu-system-x86_64 -nodefaults -no-user-config -nographic \
  -accel "$accel" -cpu max -m 512M -smp 2 -no-reboot \
  -kernel "$kernel" -initrd "$work/initrd" \
  -append 'console=ttyS0 quiet panic=-1 oops=panic' \
  -serial "file:$work/console.log" -serial "file:$work/out.log" </dev/null
qrc=$?
set -e
end=$(date +%s.%N)
cat "$work/out.log" | tr -d '\r' | grep -v '^ACV_VM_EXIT=' || true
rc="$(tr -d '\r' <"$work/out.log" | sed -n 's/^ACV_VM_EXIT=\([0-9]*\)$/\1/p' | tail -1)"
log "guest ran $(awk "BEGIN{printf \"%.1f\", $end-$start}") s (qemu exit $qrc)"
if [ -z "$rc" ]; then
  log "the guest reported no exit status; console:"
  tail -n 80 "$work/console.log" >&2 || true
  exit 99
fi
exit "$rc"
