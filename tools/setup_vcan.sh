#!/usr/bin/env bash
# Set up a virtual SocketCAN interface vcan0 on a developer's Linux machine, so that the
# vcan0 tests run (they skip, saying so, where vcan0 does not exist) and so that
# `hpfc sim --interface socketcan --channel vcan0` can be watched with `candump vcan0`.
# Needs root and a kernel with the vcan module (this project's CI machines have none).
set -euo pipefail
name="${1:-vcan0}"
if ! modprobe vcan 2>/dev/null; then
  echo "setup_vcan: the kernel has no vcan module (modprobe vcan failed)" >&2
  exit 1
fi
if ! ip link show "$name" >/dev/null 2>&1; then
  ip link add dev "$name" type vcan
fi
ip link set up "$name"
ip -details link show "$name"
echo "ready: $name (try: candump $name)"
