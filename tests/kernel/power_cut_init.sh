#!/bin/busybox sh
# /init of the power-cut guest: mounts the virtio disk (ext4, as a real server's data disk) and
# runs ngpmpc-server on it, reachable from the host through QEMU's user network. The host kills
# QEMU mid-upload (the power cut) and boots this again from the same disk.
/bin/busybox --install -s /bin
export PATH=/bin:/sbin:/usr/bin:/usr/sbin
export LD_LIBRARY_PATH=/ngpmpc/lib
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
mount -t tmpfs tmpfs /tmp
echo "ngpmpc-guest: kernel $(uname -r) up"
for m in $(cat /modules.order); do
  insmod "$m" 2> /dev/null || echo "ngpmpc-guest: insmod $m failed"
done
for i in $(seq 50); do [ -b /dev/vda ] && break; sleep 0.1; done
echo "ngpmpc-guest: modules loaded; mounting /dev/vda"
mkdir -p /data
mount -t ext4 /dev/vda /data || { echo "NGPMPC_POWER_CUT_ERROR=mount"; poweroff -f; }
echo "ngpmpc-guest: /dev/vda mounted"
/sbin/ip link set lo up
/sbin/ip addr add 10.0.2.15/24 dev eth0
/sbin/ip link set eth0 up
/sbin/ip route add default via 10.0.2.2
# ngpmpc.fault=skip-file-fsync on the kernel command line: the server built with
# NGPMPC_FAULT_INJECTION skips each file's fsync (the test must then see frames lost).
case " $(cat /proc/cmdline) " in
  *" ngpmpc.fault=skip-file-fsync "*) export NGPMPC_FAULT_SKIP_FILE_FSYNC=1 ;;
esac
echo "NGPMPC_POWER_CUT_SERVER_START"
/ngpmpc/ngpmpc-server --data /data/store --listen 0.0.0.0:50051 --insecure --workers 1
echo "NGPMPC_POWER_CUT_SERVER_EXIT=$?"
poweroff -f
