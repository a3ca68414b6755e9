#!/usr/bin/env bash
# Boots Debian's kernel under QEMU (software emulation, no KVM needed) with a small initramfs
# holding busybox, the CAN and vivid modules, and the project's test binaries, runs the
# kernel-interface tests inside, and passes or fails with them.
#
#   run_kernel_tests.sh WORK_DIR SOURCE_DIR
#
# The guest's binaries are built in WORK_DIR/build for a generic x86-64 CPU (QEMU's software
# CPU has no AVX-512, which -march=native would use); the build and the image are cached there
# and redone only when an input changes.
set -euo pipefail
work=$1 source=$2
here=$(cd "$(dirname "$0")" && pwd)
timeout_s=${NGPMPC_KERNEL_TIMEOUT_S:-900}

# What the guest needs from the host: without it the test is skipped (exit 77), with the reason.
skip() {
  echo "kernel tests: SKIPPED: $1: run deploy/install-deps.sh" >&2
  exit 77
}
qemu=$(command -v qemu-system-x86_64 || true)
[ -n "$qemu" ] || skip "qemu-system-x86_64 is missing (package qemu-system-x86)"
kernel=$(ls /boot/vmlinuz-* 2>/dev/null | sort -V | tail -1 || true)
[ -n "$kernel" ] || skip "no /boot/vmlinuz-* (package linux-image-amd64)"
kver=${kernel#/boot/vmlinuz-}
[ -d "/lib/modules/$kver" ] || skip "/lib/modules/$kver is missing (package linux-image-amd64)"
[ -x /bin/busybox ] || skip "/bin/busybox is missing (package busybox-static)"
for tool in modprobe cpio gzip /usr/sbin/ip; do
  command -v "$tool" > /dev/null || skip "$tool is missing (packages kmod, cpio, iproute2)"
done

mkdir -p "$work"
echo "kernel tests: building the guest binaries (generic x86-64) in $work/build"
cmake -S "$source" -B "$work/build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DNGPMPC_NATIVE=OFF \
  -DNGPMPC_BUILD_BENCH=OFF > "$work/cmake.log" 2>&1 || { cat "$work/cmake.log" >&2; exit 1; }
cmake --build "$work/build" -j "$(nproc)" --target kernel_guest_test ngpmpc-bridge \
  > "$work/build.log" 2>&1 || { tail -50 "$work/build.log" >&2; exit 1; }
guest_test=$work/build/tests/kernel_guest_test
bridge=$work/build/firmware_bridge/ngpmpc-bridge
image=$work/initramfs.cpio.gz
stamp=$work/initramfs.stamp
key=$( (sha256sum "$guest_test" "$bridge" "$here/guest_init.sh" "$0" /usr/sbin/ip \
        "$source"/model/robots/*/*; echo "$kver") | sha256sum | cut -d' ' -f1)
if [ ! -f "$image" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$key" ]; then
  echo "kernel tests: building the guest image for kernel $kver"
  root=$work/root
  rm -rf "$root"
  mkdir -p "$root"/{bin,sbin,usr/bin,usr/sbin,proc,sys,dev,tmp,ngpmpc/lib,lib/modules,lib64}
  cp /bin/busybox "$root/bin/busybox"
  cp "$here/guest_init.sh" "$root/init"
  chmod +x "$root/init"
  # Modules in load order, dependencies first (modprobe reads modules.dep; nothing is loaded here).
  : > "$root/modules.order"
  for m in can can-raw can-dev vcan vivid; do
    modprobe --show-depends -S "$kver" "$m" | awk '$1 == "insmod" {print $2}' | while read -r ko; do
      dest=$root/lib/modules/$(basename "$ko")
      if [ ! -f "$dest" ]; then
        case "$ko" in
          *.xz) xz -dc "$ko" > "${dest%.xz}"; dest=${dest%.xz} ;;
          *.zst) zstd -dcq "$ko" > "${dest%.zst}"; dest=${dest%.zst} ;;
          *) cp "$ko" "$dest" ;;
        esac
        echo "/lib/modules/$(basename "$dest")" >> "$root/modules.order"
      fi
    done
  done
  # iproute2's ip (busybox's cannot create vcan links) and the test binaries, with their libraries.
  copy_with_libs() {
    cp "$1" "$2"
    ldd "$1" | awk '/=>/ {print $3} /ld-linux/ {print $1}' | while read -r lib; do
      [ -f "$lib" ] && cp -n "$lib" "$root/ngpmpc/lib/" || true
    done
  }
  copy_with_libs /usr/sbin/ip "$root/sbin/ip"
  copy_with_libs "$guest_test" "$root/ngpmpc/kernel_guest_test"
  copy_with_libs "$bridge" "$root/ngpmpc/ngpmpc-bridge"
  cp "$root/ngpmpc/lib/ld-linux-x86-64.so.2" "$root/lib64/ld-linux-x86-64.so.2"
  # The bundled robot (the bridge reads the Panda's limits from it) at a fixed guest path, named
  # by NGPMPC_ROBOTS_DIR in /init: the host's checkout may be anywhere, /tmp included (which the
  # guest covers with a tmpfs).
  cp -r "$source/model/robots" "$root/ngpmpc/robots"
  (cd "$root" && find . | cpio -o -H newc --quiet | gzip -1) > "$image.tmp"
  mv "$image.tmp" "$image"
  echo "$key" > "$stamp"
  echo "kernel tests: image $(du -h "$image" | cut -f1)"
fi

log=$work/console.log
echo "kernel tests: booting $kernel under QEMU (software emulation), limit ${timeout_s} s"
start=$(date +%s)
set +e
timeout "$timeout_s" "$qemu" -nographic -no-reboot -m 2048 -smp 2 -cpu max \
  -kernel "$kernel" -initrd "$image" -nic none \
  -append "console=ttyS0 rdinit=/init panic=-1 quiet loglevel=3" > "$log" 2>&1
qemu_rc=$?
set -e
tr -d '\r' < "$log" | grep -v '^\s*$' | sed 's/^/guest| /'
echo "kernel tests: QEMU ran $(( $(date +%s) - start )) s"
if [ "$qemu_rc" -eq 124 ]; then
  echo "kernel tests: the guest did not finish within ${timeout_s} s" >&2
  exit 1
fi
status=$(tr -d '\r' < "$log" | sed -n 's/.*NGPMPC_KERNEL_TESTS_EXIT=\([0-9]*\).*/\1/p' | tail -1)
if [ -z "$status" ]; then
  echo "kernel tests: the guest never reported a result (boot failure? see the console above)" >&2
  exit 1
fi
exit "$status"
