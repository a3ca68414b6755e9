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
  libopencv-dev
  nlohmann-json3-dev libcli11-dev libspdlog-dev libfmt-dev
  libyaml-cpp-dev liburdfdom-dev liburdfdom-headers-dev
  libsqlite3-dev
  libgrpc++-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc
  libgtest-dev libgmock-dev libbenchmark-dev
  linux-libc-dev
  # Kernel-interface tests (tests/kernel): Debian's kernel with its vcan and vivid modules,
  # booted under QEMU with a busybox initramfs.
  linux-image-amd64 qemu-system-x86 busybox-static kmod cpio iproute2 xz-utils zstd
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
echo "install-deps: done"
