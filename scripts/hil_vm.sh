#!/usr/bin/env bash
# Run the SocketCAN (vcan0) variant of the HIL tests (tests/hil, marker "socketcan") inside
# the vcan VM: the machines here have no CAN in their kernel, the VM has vcan0 and vcan1.
#
#   scripts/hil_vm.sh                 # the default subset: NMT start, strokes, fault + EMCY
#   scripts/hil_vm.sh -k remapped     # other pytest arguments instead of the default subset
#   scripts/hil_vm.sh --all           # every socketcan-marked HIL test (slow: ~30x emulation)
#
# The VM emulates the CPU (about 30x slower than the host), so the node runs at a low speed
# (SVA_HIL_SPEED, default 2) and every timeout is stretched (SVA_HIL_TIMEOUT_SCALE, default
# 10). The VM tool: $VCAN_VM, else shared/tools/vcan-vm/run beside the repository, else
# /work/shared/tools/vcan-vm/run. Its time limit: HIL_VM_TIMEOUT seconds (default 900).
# A JUnit report is written to vm-out/hil-vm.xml. The exit status is pytest's.
#
# The VM's emulated CPU ("QEMU Virtual CPU", no SSSE3/SSE4.2/POPCNT) is below the x86-64-v2
# baseline of the numpy wheel in .venv (2.4: "Illegal instruction" on import, and pytest dies
# without a word). So the VM run puts an older numpy with an SSE3 baseline first on
# PYTHONPATH: installed once with pip into $SVA_HIL_VM_SITE (default
# ~/.cache/sva-hil-vm/numpy-$VM_NUMPY), outside the repository; then this checkout's src/
# (so a worktree tests its own code, whatever .venv's editable install points to); the rest
# is .venv's. .venv may be a symbolic link (e.g. in a git worktree outside /tmp).
set -euo pipefail
cd "$(dirname "$0")/.."

vm=${VCAN_VM:-}
if [[ -z $vm ]]; then
  for candidate in ../shared/tools/vcan-vm/run /work/shared/tools/vcan-vm/run; do
    if [[ -x $candidate ]]; then vm=$candidate; break; fi
  done
fi
[[ -n $vm && -x $vm ]] || { echo "hil_vm.sh: the vcan VM tool was not found (set VCAN_VM)" >&2; exit 2; }
[[ -x .venv/bin/pytest ]] || { echo "hil_vm.sh: no .venv: run scripts/bootstrap.sh first" >&2; exit 2; }

VM_NUMPY=${VM_NUMPY:-2.2.6}
site=${SVA_HIL_VM_SITE:-${XDG_CACHE_HOME:-$HOME/.cache}/sva-hil-vm/numpy-$VM_NUMPY}
if [[ ! -f $site/numpy/__init__.py ]]; then
  echo "hil_vm.sh: installing numpy==$VM_NUMPY for the VM into $site (once)" >&2
  .venv/bin/python -m pip install -q --disable-pip-version-check --target "$site" \
    "numpy==$VM_NUMPY"
fi

default_subset=(-k "nmt_start or open_then_close or position_sensor_fault_substituted")
if [[ ${1:-} == --all ]]; then
  shift
  args=("$@")
elif [[ $# -gt 0 ]]; then
  args=("$@")
else
  args=("${default_subset[@]}")
fi

# Only a few variables reach the VM (see the VM tool), so the settings go in the command.
# $VM_OUT is defined inside the VM only: hence the inner bash -c.
# SVA_CANOPENLINUX (a CANopenLinux build, scripts/build_canopenlinux.sh) is passed on for
# tests/hil/test_canopenlinux.py; empty, that test skips.
inner='exec env SVA_HIL_SPEED="$1" SVA_HIL_TIMEOUT_SCALE="$2" PYTHONPATH="$3" \
  SVA_CANOPENLINUX="$4" PYTHONDONTWRITEBYTECODE=1 .venv/bin/python -m pytest \
  -p no:cacheprovider -m socketcan tests/hil -q -rA --junitxml="$VM_OUT/hil-vm.xml" "${@:5}"'
exec "$vm" -t "${HIL_VM_TIMEOUT:-900}" bash -c "$inner" hil_vm \
  "${SVA_HIL_SPEED:-2}" "${SVA_HIL_TIMEOUT_SCALE:-10}" "$site:$PWD/src" \
  "${SVA_CANOPENLINUX:-}" "${args[@]}"
