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

source "$here/guest_lib.sh"
find_guest_kernel
build_guest_binaries kernel_guest_test ngpmpc-bridge
guest_test=$work/build/tests/kernel_guest_test
bridge=$work/build/firmware_bridge/ngpmpc-bridge
image=$work/initramfs.cpio.gz
stamp=$work/initramfs.stamp
key=$( (sha256sum "$guest_test" "$bridge" "$here/guest_init.sh" "$here/guest_lib.sh" "$0" \
        /usr/sbin/ip "$source"/model/robots/*/*; echo "$kver") | sha256sum | cut -d' ' -f1)
if [ ! -f "$image" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$key" ]; then
  echo "kernel tests: building the guest image for kernel $kver"
  new_guest_root "$work/root" "$here/guest_init.sh"
  add_guest_modules can can-raw can-dev vcan vivid
  # iproute2's ip (busybox's cannot create vcan links) and the test binaries, with their libraries.
  copy_with_libs /usr/sbin/ip "$root/sbin/ip"
  copy_with_libs "$guest_test" "$root/ngpmpc/kernel_guest_test"
  copy_with_libs "$bridge" "$root/ngpmpc/ngpmpc-bridge"
  # The bundled robot (the bridge reads the Panda's limits from it) at a fixed guest path, named
  # by NGPMPC_ROBOTS_DIR in /init: the host's checkout may be anywhere, /tmp included (which the
  # guest covers with a tmpfs).
  cp -r "$source/model/robots" "$root/ngpmpc/robots"
  pack_guest_root "$image"
  echo "$key" > "$stamp"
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
