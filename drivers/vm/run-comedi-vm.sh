#!/bin/bash
# The comedi backend against the real comedi kernel stack: boots Debian's stock
# kernel in qemu (TCG, software emulation), loads comedi and four comedi_test
# virtual boards, and runs the project's own test runner (maglev-comedi-check
# vm-selftest, built from drivers/src/bin/) inside the VM against
# /dev/comedi0..3 with calibration/channels/comedi-test-vm.toml. The result
# comes back over the serial console; this script exits 0 only when the
# `MAGLEV-COMEDI PASS` line and `MAGLEV_RC=0` arrive before the timeout.
#
# Usage: drivers/vm/run-comedi-vm.sh [--workdir DIR] [--bin PATH] [--ticks N] [--timeout S]
# Needs root for apt-get (only for packages that are missing) and no network
# but Debian's archive. The kernel package is cached in the work directory.
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
WORK=""
BIN=""
TICKS=10000
TIMEOUT=110
while [ $# -gt 0 ]; do
    case "$1" in
        --workdir) WORK=$2; shift 2 ;;
        --bin) BIN=$2; shift 2 ;;
        --ticks) TICKS=$2; shift 2 ;;
        --timeout) TIMEOUT=$2; shift 2 ;;
        *) echo "run-comedi-vm.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
WORK=${WORK:-${CARGO_TARGET_DIR:-$ROOT/target}/comedi-vm}
MAP=$ROOT/calibration/channels/comedi-test-vm.toml
T0=$(date +%s.%N)
say() { echo "[comedi-vm] $*"; }
elapsed() { echo "$(date +%s.%N) $1" | awk '{printf "%.1f", $1 - $2}'; }

# 1. Host packages (installed only when missing).
PKGS="qemu-system-x86 busybox-static libcomedi0 cpio kmod xz-utils"
MISSING=""
for p in $PKGS; do dpkg -s "$p" >/dev/null 2>&1 || MISSING="$MISSING $p"; done
if [ -n "$MISSING" ]; then
    say "installing$MISSING"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends $MISSING >/dev/null
fi

# 2. The test runner, built for the host (the VM runs the same glibc).
if [ -z "$BIN" ]; then
    say "building maglev-comedi-check"
    (cd "$ROOT" && cargo build -q --release -p maglev-drivers --bin maglev-comedi-check)
    BIN=${CARGO_TARGET_DIR:-$ROOT/target}/release/maglev-comedi-check
fi
[ -x "$BIN" ] || { echo "run-comedi-vm.sh: no test runner at $BIN" >&2; exit 1; }

# 3. Debian's stock kernel (cached), its comedi modules, an uncompressed vmlinux.
mkdir -p "$WORK"
cd "$WORK"
KPKG=$(apt-cache depends linux-image-amd64 | awk '/Depends: linux-image-[0-9]/{print $2; exit}')
[ -n "$KPKG" ] || { echo "run-comedi-vm.sh: apt-cache finds no linux-image-amd64 (run apt-get update)" >&2; exit 1; }
if [ ! -d "kernel/$KPKG" ]; then
    say "fetching $KPKG"
    rm -rf kernel.tmp && mkdir -p kernel.tmp && chown _apt kernel.tmp 2>/dev/null || true
    (cd kernel.tmp && apt-get download -qq "$KPKG" && dpkg-deb -x "${KPKG}"_*.deb x)
    mkdir -p kernel && mv kernel.tmp/x "kernel/$KPKG" && rm -rf kernel.tmp
fi
K=kernel/$KPKG
KVER=$(ls "$K/lib/modules")
if [ ! -s "$K/vmlinux" ]; then
    # qemu boots the uncompressed vmlinux directly (PVH), skipping ~3 s of xz under TCG.
    OFF=$(LC_ALL=C grep -aobUP '\xfd7zXZ\x00' "$K/boot/vmlinuz-$KVER" | head -n1 | cut -d: -f1)
    tail -c +$((OFF + 1)) "$K/boot/vmlinuz-$KVER" | xz -dc --single-stream > "$K/vmlinux" 2>/dev/null || true
fi
if [ -s "$K/vmlinux" ]; then KERNEL=$K/vmlinux; else KERNEL=$K/boot/vmlinuz-$KVER; fi

# 4. The initramfs: busybox, the runner with its shared libraries and loader,
#    libcomedi.so.0 (dlopen'ed, so not in ldd's list), comedi_config, the modules.
R=rootfs
rm -rf $R
mkdir -p $R/bin $R/usr/bin $R/usr/lib $R/lib64 $R/proc $R/sys $R/dev $R/maglev \
    $R/lib/modules/$KVER/kernel/drivers
cp /bin/busybox $R/bin/
cp "$BIN" $R/bin/maglev-comedi-check
cp /usr/sbin/comedi_config $R/usr/bin/
cp "$MAP" $R/maglev/comedi-test-vm.toml
copy_libs() {
    ldd "$1" | awk '/=> \//{print $3} /^[ \t]*\/lib/{print $1}' | while read -r lib; do
        mkdir -p "$R$(dirname "$lib")"
        cp -L "$lib" "$R$lib"
    done
}
copy_libs "$BIN"
copy_libs /usr/sbin/comedi_config
LIBCOMEDI=$(readlink -f /usr/lib/libcomedi.so.0)
cp -L "$LIBCOMEDI" $R/usr/lib/libcomedi.so.0
copy_libs "$LIBCOMEDI"
cp -a "$K/lib/modules/$KVER/kernel/drivers/comedi" "$R/lib/modules/$KVER/kernel/drivers/"
cp "$K/lib/modules/$KVER/modules.order" "$K/lib/modules/$KVER"/modules.builtin* "$R/lib/modules/$KVER/"
depmod -b $R "$KVER"
cat > $R/init <<INIT
#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin:/usr/bin LD_LIBRARY_PATH=/usr/lib
mount -t proc proc /proc; mount -t sysfs sysfs /sys; mount -t devtmpfs devtmpfs /dev
echo "MAGLEV_BOOTED uptime=\$(cut -d' ' -f1 /proc/uptime)"
RC=1
if modprobe comedi comedi_num_legacy_minors=4 && modprobe comedi_test noauto=1; then
    OK=1
    for n in 0 1 2 3; do comedi_config /dev/comedi\$n comedi_test 1000000,1000000 || OK=0; done
    cat /proc/comedi
    if [ \$OK = 1 ]; then
        maglev-comedi-check vm-selftest --ticks $TICKS /maglev/comedi-test-vm.toml
        RC=\$?
    fi
fi
echo "MAGLEV_RC=\$RC uptime=\$(cut -d' ' -f1 /proc/uptime)"
poweroff -f
INIT
chmod +x $R/init
(cd $R && find . | cpio -o -H newc --quiet) | gzip -1 > initramfs.cpio.gz
T1=$(date +%s.%N)
say "initramfs ready ($(du -h initramfs.cpio.gz | cut -f1)) after $(elapsed "$T0") s; booting $KPKG"

# 5. Boot under TCG; the serial console is the result channel.
set +e
timeout "$TIMEOUT" qemu-system-x86_64 -accel tcg -cpu max -m 256M -smp 1 -nographic -no-reboot \
    -nodefaults -serial stdio -monitor none -kernel "$KERNEL" -initrd initramfs.cpio.gz \
    -append "console=ttyS0 panic=-1 loglevel=4" > serial.log 2>&1
QRC=$?
set -e
cat serial.log
say "VM boot + test $(elapsed "$T1") s (qemu exit $QRC), total $(elapsed "$T0") s; log $WORK/serial.log"
if [ $QRC = 124 ]; then
    echo "comedi VM test FAIL: no result within ${TIMEOUT} s" >&2
    exit 1
fi
if grep -q '^MAGLEV-COMEDI PASS' serial.log && grep -q '^MAGLEV_RC=0' serial.log; then
    echo "comedi VM test PASS: $(grep '^MAGLEV-COMEDI PASS' serial.log)"
    exit 0
fi
echo "comedi VM test FAIL: $(grep -E '^(MAGLEV-COMEDI|MAGLEV_RC)' serial.log | tr '\n' ' ')" >&2
exit 1
