#!/usr/bin/env bash
# Build CANopenLinux (canopend + cocomm, CANopenNode's Linux master with a CiA 309-3 gateway)
# outside this repository, for the independent-master HIL test (tests/hil/test_canopenlinux.py).
#
#   scripts/build_canopenlinux.sh            # clone from GitHub (with its CANopenNode submodule)
#   CANOPENLINUX_SRC=DIR scripts/build_canopenlinux.sh   # build a checkout you already have
#
# The build goes to $SVA_CANOPENLINUX (default ~/.cache/sva-canopenlinux): never into the
# repository. It prints the folder to export as SVA_CANOPENLINUX for the test; then
#   SVA_CANOPENLINUX=... scripts/hil_vm.sh -k canopenlinux
set -euo pipefail
dest=${SVA_CANOPENLINUX:-${XDG_CACHE_HOME:-$HOME/.cache}/sva-canopenlinux}
if [[ ! -d $dest/.git ]]; then
  mkdir -p "$(dirname "$dest")"
  if [[ -n ${CANOPENLINUX_SRC:-} ]]; then
    git clone -q "$CANOPENLINUX_SRC" "$dest"
    if [[ -d $CANOPENLINUX_SRC/CANopenNode/.git || -f $CANOPENLINUX_SRC/CANopenNode/.git ]]; then
      rm -rf "$dest/CANopenNode" && git clone -q "$CANOPENLINUX_SRC/CANopenNode" "$dest/CANopenNode"
    fi
  else
    git clone -q --recurse-submodules https://github.com/CANopenNode/CANopenLinux.git "$dest"
  fi
fi
[[ -f $dest/CANopenNode/CANopen.h ]] || git -C "$dest" submodule update --init -q
echo "build_canopenlinux: building in $dest" >&2
make -s -C "$dest" >&2
make -s -C "$dest/cocomm" >&2
echo "$dest"
