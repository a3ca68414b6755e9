#!/usr/bin/env bash
# Installs every Debian package that ngpmpc's build, tests and benchmarks need.
# Idempotent: packages already present are left alone, and apt is only asked to
# refresh its lists when something is missing.
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git clang-format
  libeigen3-dev
  libembree-dev
  libopenvdb-dev libtbb-dev libblosc-dev libboost-iostreams-dev
  libassimp-dev
  libopencv-dev libopencv-contrib-dev
  colmap
  nlohmann-json3-dev libcli11-dev libspdlog-dev libfmt-dev
  libyaml-cpp-dev liburdfdom-dev liburdfdom-headers-dev
  libsqlite3-dev
  libgrpc++-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc
  zlib1g-dev openssl libssl-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  clang libclang-rt-14-dev
  linux-libc-dev
  python3 python3-canmatrix
)
# Kernel-interface tests (tests/kernel): Debian's kernel with its vcan and vivid modules, booted
# under QEMU with a busybox initramfs. Installed after the rest; where a machine cannot take a
# kernel package, the build goes on and the kernel test reports itself skipped with the reason.
kernel_test_packages=(
  linux-image-amd64 qemu-system-x86 busybox-static kmod cpio iproute2 xz-utils zstd
)

missing_of() {
  local p
  for p in "$@"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
      echo "$p"
    fi
  done
}
mapfile -t missing < <(missing_of "${packages[@]}")
mapfile -t missing_kernel < <(missing_of "${kernel_test_packages[@]}")

if [ ${#missing[@]} -eq 0 ] && [ ${#missing_kernel[@]} -eq 0 ]; then
  echo "install-deps: all $(( ${#packages[@]} + ${#kernel_test_packages[@]} )) packages present"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
if [ ${#missing[@]} -gt 0 ]; then
  echo "install-deps: installing ${missing[*]}"
  $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
fi
if [ ${#missing_kernel[@]} -gt 0 ]; then
  echo "install-deps: installing for the kernel-interface tests: ${missing_kernel[*]}"
  if ! $SUDO apt-get install -y -q --no-install-recommends "${missing_kernel[@]}"; then
    echo "install-deps: WARNING: the kernel-interface test packages did not install;" \
         "ctest -L kernel will report itself skipped" >&2
  fi
fi
echo "install-deps: done"
