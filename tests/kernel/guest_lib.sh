# Shared by the QEMU harnesses (run_kernel_tests.sh, run_power_cut.sh): sourced, not run.
# Needs $work, $source and $here set by the caller.

# Missing host tools skip the test (exit 77) with the reason.
skip() {
  echo "kernel tests: SKIPPED: $1: run deploy/install-deps.sh" >&2
  exit 77
}

# Sets $qemu, $kernel and $kver, or skips.
find_guest_kernel() {
  qemu=$(command -v qemu-system-x86_64 || true)
  [ -n "$qemu" ] || skip "qemu-system-x86_64 is missing (package qemu-system-x86)"
  kernel=$(ls /boot/vmlinuz-* 2>/dev/null | sort -V | tail -1 || true)
  [ -n "$kernel" ] || skip "no /boot/vmlinuz-* (package linux-image-amd64)"
  kver=${kernel#/boot/vmlinuz-}
  [ -d "/lib/modules/$kver" ] || skip "/lib/modules/$kver is missing (package linux-image-amd64)"
  [ -x /bin/busybox ] || skip "/bin/busybox is missing (package busybox-static)"
  local tool
  for tool in modprobe cpio gzip /usr/sbin/ip "$@"; do
    command -v "$tool" > /dev/null || skip "$tool is missing (packages kmod, cpio, iproute2)"
  done
}

# Builds the guest's binaries (generic x86-64: QEMU's software CPU has no AVX-512) in
# $work/build: build_guest_binaries TARGET... [-- EXTRA_CMAKE_ARGS...]
build_guest_binaries() {
  local targets=() extra=()
  while [ $# -gt 0 ] && [ "$1" != "--" ]; do targets+=("$1"); shift; done
  [ $# -gt 0 ] && shift && extra=("$@")
  mkdir -p "$work"
  echo "kernel tests: building the guest binaries (generic x86-64) in $work/build"
  cmake -S "$source" -B "$work/build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DNGPMPC_NATIVE=OFF \
    -DNGPMPC_BUILD_BENCH=OFF "${extra[@]}" > "$work/cmake.log" 2>&1 ||
    { cat "$work/cmake.log" >&2; exit 1; }
  cmake --build "$work/build" -j "$(nproc)" --target "${targets[@]}" \
    > "$work/build.log" 2>&1 || { tail -50 "$work/build.log" >&2; exit 1; }
}

# An empty guest root in $root with busybox and INIT as /init: new_guest_root ROOT INIT
new_guest_root() {
  root=$1
  rm -rf "$root"
  mkdir -p "$root"/{bin,sbin,usr/bin,usr/sbin,proc,sys,dev,tmp,ngpmpc/lib,lib/modules,lib64}
  cp /bin/busybox "$root/bin/busybox"
  cp "$2" "$root/init"
  chmod +x "$root/init"
  : > "$root/modules.order"
}

# Modules in load order, dependencies first, listed in $root/modules.order for /init to insmod
# (modprobe reads modules.dep; nothing is loaded here): add_guest_modules MODULE...
add_guest_modules() {
  local m
  for m in "$@"; do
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
}

# A binary and the shared libraries it needs: copy_with_libs SRC DEST
copy_with_libs() {
  cp "$1" "$2"
  ldd "$1" | awk '/=>/ {print $3} /ld-linux/ {print $1}' | while read -r lib; do
    [ -f "$lib" ] && cp -n "$lib" "$root/ngpmpc/lib/" || true
  done
  cp -n "$root/ngpmpc/lib/ld-linux-x86-64.so.2" "$root/lib64/ld-linux-x86-64.so.2" 2>/dev/null || true
}

# The root packed as a gzip'd cpio: pack_guest_root IMAGE
pack_guest_root() {
  (cd "$root" && find . | cpio -o -H newc --quiet | gzip -1) > "$1.tmp"
  mv "$1.tmp" "$1"
  echo "kernel tests: image $(du -h "$1" | cut -f1)"
}
