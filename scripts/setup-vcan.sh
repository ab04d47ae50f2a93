#!/usr/bin/env bash
# setup-vcan.sh — create virtual SocketCAN interfaces for sva (Linux with CAN support, as root).
#
#   usage:  sudo scripts/setup-vcan.sh [NAME...]      default: vcan0
#           sudo scripts/setup-vcan.sh vcan0 vcan1    two buses (e.g. A/B redundancy)
#           sudo scripts/setup-vcan.sh --down [NAME...]   remove them again
#
# Loads the vcan kernel module, creates each interface if it is missing and brings it up.
# Safe to run again: existing interfaces are left as they are (only brought up).
# vcan has no bit rate; sva's 50 kbit/s default only matters on real CAN hardware
# (ip link set can0 type can bitrate 50000).
# Without kernel CAN support (no vcan module) use the loopback CAN hub instead: svahub,
# then --bus ws://127.0.0.1:54701/.
set -euo pipefail

prog=${0##*/}
die() { echo "$prog: error: $*" >&2; exit 1; }
say() { echo "$prog: $*"; }

down=0
if [[ ${1:-} == --down ]]; then down=1; shift; fi
if [[ ${1:-} == -h || ${1:-} == --help ]]; then sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0; fi
names=("$@")
((${#names[@]})) || names=(vcan0)

for name in "${names[@]}"; do
  [[ $name =~ ^[A-Za-z][A-Za-z0-9_.-]{0,14}$ ]] || die "not an interface name: '$name'"
done
[[ $(uname -s) == Linux ]] || die "SocketCAN needs Linux (this is $(uname -s)); use svahub instead"
command -v ip >/dev/null || die "'ip' not found (install iproute2)"
((EUID == 0)) || die "must run as root (try: sudo $0 ${*:-})"

if ((down)); then
  for name in "${names[@]}"; do
    if [[ -e /sys/class/net/$name ]]; then
      ip link delete "$name" && say "removed $name"
    else
      say "$name does not exist"
    fi
  done
  exit 0
fi

if [[ ! -d /sys/module/vcan ]]; then
  modprobe vcan 2>/dev/null || die "cannot load the vcan kernel module: this kernel has no \
SocketCAN support (try: modprobe vcan; or use the loopback CAN hub: svahub)"
  say "loaded kernel module vcan"
fi

for name in "${names[@]}"; do
  if [[ -e /sys/class/net/$name ]]; then
    kind=$(ip -details link show "$name" | awk '/^ +vcan/ {print "vcan"; exit}')
    [[ $kind == vcan ]] || say "warning: $name exists and is not a vcan interface; leaving its type alone"
  else
    ip link add dev "$name" type vcan || die "cannot create $name"
    say "created $name"
  fi
  ip link set "$name" up || die "cannot bring $name up"
  say "$name is up"
done
