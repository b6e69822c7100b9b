#!/bin/sh
# Create vcan0 and vcan1 (CAN FD: mtu 72) on a machine whose kernel has the vcan module.
# Idempotent: existing interfaces are set to mtu 72 and brought up. Needs root:
#   sudo sh tools/vcan_setup.sh
set -eu
modprobe vcan
for ch in vcan0 vcan1; do
    if ! ip link show dev "$ch" >/dev/null 2>&1; then
        ip link add dev "$ch" type vcan
    fi
    if [ "$(cat /sys/class/net/$ch/mtu)" != 72 ]; then
        ip link set dev "$ch" down  # vcan refuses an MTU change while up
        ip link set dev "$ch" mtu 72
    fi
    ip link set dev "$ch" up
done
ip -details -brief link show type vcan
