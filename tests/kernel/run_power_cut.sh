#!/usr/bin/env bash
# Power loss, not only kill -9: ngpmpc-server runs in a QEMU guest (Debian's kernel, software
# emulation) with its data folder on an ext4 virtio disk that bypasses the host's page cache
# (cache=none where the host file system allows O_DIRECT, else cache=writeback, which honours the
# guest's flushes). A client on the host uploads frames; QEMU is killed at a random point (the
# power cut, which takes the guest's page cache with it), the guest boots again from the same disk,
# and every acknowledged frame must still be there: in the metadata (GetScan, after the server's
# recovery) and on the disk with its CRC (read out of the image with debugfs while QEMU is down).
#
#   run_power_cut.sh WORK_DIR SOURCE_DIR CLIENT [CUTS] [--skip-file-fsync]
#
# CLIENT is the host build's tests/power_cut_client. --skip-file-fsync boots the server with one
# fsync removed (a build with NGPMPC_FAULT_INJECTION): the run must then report lost frames.
# Prints one line per check and a summary; exits 0 when nothing acknowledged was lost.
set -euo pipefail
work=$1 source=$2 client=$3 cuts=${4:-20} fault=${5:-}
here=$(cd "$(dirname "$0")" && pwd)
source "$here/guest_lib.sh"
find_guest_kernel mkfs.ext4 debugfs
build_guest_binaries ngpmpc-server -- -DNGPMPC_FAULT_INJECTION=ON -DNGPMPC_BUILD_TESTS=OFF
server=$work/build/server/ngpmpc-server
image=$work/power-cut-initramfs.cpio.gz
stamp=$work/power-cut-initramfs.stamp
key=$( (sha256sum "$server" "$here/power_cut_init.sh" "$here/guest_lib.sh" "$0" /usr/sbin/ip; \
        echo "$kver") | sha256sum | cut -d' ' -f1)
if [ ! -f "$image" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$key" ]; then
  echo "power-cut: building the guest image for kernel $kver"
  new_guest_root "$work/power-cut-root" "$here/power_cut_init.sh"
  add_guest_modules virtio_pci virtio_blk virtio_net ext4 crc32c_generic
  copy_with_libs /usr/sbin/ip "$root/sbin/ip"
  copy_with_libs "$server" "$root/ngpmpc/ngpmpc-server"
  pack_guest_root "$image"
  echo "$key" > "$stamp"
fi

run=$work/power-cut-run${fault:+-fault}
rm -rf "$run"
mkdir -p "$run/state"
disk=$run/disk.img
truncate -s 512M "$disk"
mkfs.ext4 -q -F -E lazy_itable_init=0,lazy_journal_init=0 "$disk"
cache=none
if ! dd if=/dev/zero of="$run/odirect" bs=4096 count=1 oflag=direct 2> /dev/null; then
  cache=writeback
fi
rm -f "$run/odirect"
append="console=ttyS0 rdinit=/init panic=-1 quiet loglevel=4"
[ "$fault" = "--skip-file-fsync" ] && append="$append ngpmpc.fault=skip-file-fsync"
echo "power-cut: $cuts cuts, disk cache=$cache${fault:+, fault $fault}"

port_of() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
boot() {
  port=$(port_of)
  "$qemu" -nographic -no-reboot -m 1536 -smp 2 -cpu max -kernel "$kernel" -initrd "$image" \
    -drive "file=$disk,if=virtio,format=raw,cache=$cache" \
    -nic "user,model=virtio-net-pci,hostfwd=tcp:127.0.0.1:$port-:50051" \
    -append "$append" > "$run/console-$1.log" 2>&1 &
  qemu_pid=$!
}
acked_lines() { [ -f "$run/state/acked.log" ] && wc -l < "$run/state/acked.log" || echo 0; }

db_lines() { awk '/^db / { n++ } END { print n + 0 }' "$run/state/results.log" 2> /dev/null || echo 0; }
boot_failures=0
# Boots the guest and starts the client; returns once the client has checked the metadata (its
# "db" line), or fails after 120 s (a boot that hung: retried, and counted).
boot_and_check() {
  local tag=$1 want=$(( $(db_lines) + 1 ))
  for attempt in 1 2 3; do
    boot "$tag-$attempt"
    "$client" upload --target "127.0.0.1:$port" --state "$run/state" \
      > "$run/client-$tag.log" 2>&1 &
    client_pid=$!
    for i in $(seq 1200); do
      [ "$(db_lines)" -ge "$want" ] && return 0
      kill -0 "$client_pid" 2> /dev/null || break
      sleep 0.1
    done
    kill -9 "$qemu_pid" "$client_pid" 2> /dev/null || true
    wait "$qemu_pid" "$client_pid" 2> /dev/null || true
    boot_failures=$(( boot_failures + 1 ))
    echo "power-cut: boot $tag attempt $attempt: no server answer within 120 s" \
         "($(tr -d '\r' < "$run/console-$tag-$attempt.log" | grep -a 'ngpmpc-guest\|NGPMPC' | tail -1))"
  done
  echo "power-cut: boot $tag failed 3 times" >&2
  exit 1
}

start=$(date +%s)
for cut in $(seq 1 "$cuts"); do
  before=$(acked_lines)
  boot_and_check "$cut"
  # Wait for the first acknowledgement of this boot, then cut after a random 0.2 - 3 s.
  for i in $(seq 600); do
    [ "$(acked_lines)" -gt "$before" ] && break
    kill -0 "$client_pid" 2> /dev/null || break
    sleep 0.1
  done
  sleep "$(awk -v r=$RANDOM 'BEGIN { printf "%.2f", 0.2 + 2.8 * r / 32767 }')"
  kill -9 "$qemu_pid" 2> /dev/null || true
  wait "$qemu_pid" 2> /dev/null || true
  kill -9 "$client_pid" 2> /dev/null || true
  wait "$client_pid" 2> /dev/null || true
  echo "power-cut: cut $cut after $(( $(acked_lines) - before )) acknowledgements of this boot"
  "$client" check-image --image "$disk" --state "$run/state" || true
done
# One more boot: the metadata after the last cut.
boot_and_check final
kill -9 "$qemu_pid" "$client_pid" 2> /dev/null || true
wait 2> /dev/null || true

echo "power-cut: results (db: GetScan after each boot; image: the disk after each cut)"
sed 's/^/power-cut:   /' "$run/state/results.log"
checks=$(grep -c . "$run/state/results.log" || true)
lost=$(awk '{ for (i = 1; i <= NF; ++i) if ($i ~ /^lost=/) { split($i, a, "="); s += a[2] } } END { print s + 0 }' "$run/state/results.log")
failed=$(grep -cv ' lost=0' "$run/state/results.log" || true)
echo "power-cut: $cuts cuts, $(sort -u "$run/state/acked.log" | wc -l) frames acknowledged," \
     "$checks checks, $failed with losses, $lost lost frame-checks, $boot_failures boots retried," \
     "$(( $(date +%s) - start )) s"
[ "$checks" -eq $(( 2 * cuts + 1 )) ] || { echo "power-cut: expected $(( 2 * cuts + 1 )) checks" >&2; exit 1; }
[ "$lost" -eq 0 ]
