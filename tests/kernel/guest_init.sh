#!/bin/busybox sh
# /init of the kernel-test guest: loads the CAN and vivid modules, brings up vcan0, runs the
# kernel-interface tests and reports their exit status on the serial console, then powers off.
/bin/busybox --install -s /bin
export PATH=/bin:/sbin:/usr/bin:/usr/sbin
export LD_LIBRARY_PATH=/ngpmpc/lib
export NGPMPC_ROBOTS_DIR=/ngpmpc/robots
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
mount -t tmpfs tmpfs /tmp
mkdir -p /dev/shm && mount -t tmpfs tmpfs /dev/shm
echo "ngpmpc-guest: kernel $(uname -r)"
for m in $(cat /modules.order); do
  insmod "$m" || echo "ngpmpc-guest: insmod $m failed"
done
/sbin/ip link add dev vcan0 type vcan && /sbin/ip link set up vcan0
/sbin/ip -details link show vcan0
ls -l /dev/video* 2>&1
cd /ngpmpc
NGPMPC_BRIDGE=/ngpmpc/ngpmpc-bridge /ngpmpc/kernel_guest_test --gtest_color=no
echo "NGPMPC_KERNEL_TESTS_EXIT=$?"
poweroff -f
