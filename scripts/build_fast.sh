#!/usr/bin/env bash
# The optional compiled build: a wheel whose per-period modules (pyproject.toml [tool.sva]
# mypyc-modules) are C extensions compiled by mypyc, installed into a venv of its own (default
# .venv-fast; never the dev .venv, whose editable install must keep running the sources).
# Needs a C compiler and PyPI (the isolated build environment gets setuptools and mypy).
#
#   scripts/build_fast.sh [VENV]
#
# Results are the same as the pure-Python package's to the last bit (tests/sim/
# test_compiled_build.py: SVA_FAST_VENV=VENV). Rerun it after editing the sources: an installed
# build holds a copy of them (bench_sim --installed and that test refuse a stale one).
set -euo pipefail
cd "$(dirname "$0")/.."
# A PYTHONPATH naming src/ (as the bench commands use) shows pip the tree's egg-info: it would
# take sva-twin as installed already and install nothing.
unset PYTHONPATH
venv=$(realpath -m "${1:-.venv-fast}")
if [[ $venv == "$PWD/.venv" ]]; then
  echo "build_fast: not into the dev venv $venv (its editable install runs the sources)" >&2
  exit 2
fi
python=${PYTHON:-python3}
[[ -x $venv/bin/python ]] || "$python" -m venv "$venv"
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
start=$SECONDS
# pip builds it in an isolated environment; setup.py compiles in a build directory of its own.
SVA_MYPYC=1 "$venv/bin/python" -m pip wheel -q --no-deps -w "$out" .
wheels=("$out"/sva_twin-*.whl)
wheel=${wheels[0]}
# the same version number as any earlier build: uninstall, or pip would keep the old one
"$venv/bin/python" -m pip uninstall -q -y sva-twin 2>/dev/null || true
"$venv/bin/python" -m pip install -q "$wheel"
echo "build_fast: built $(basename "$wheel") in $((SECONDS - start)) s, installed into $venv"
# From an empty directory, so the tree's src/ cannot be what is imported.
check='import sva.plant.model as m; print(m.__file__)'
(cd "$out" && env -u PYTHONPATH "$venv/bin/python" -c "$check") | tee "$out/where"
if ! grep -q '\.so$' "$out/where"; then
  echo "build_fast: FAILED: sva.plant.model is not an extension module" >&2
  exit 1
fi
cat <<EOF
build_fast: compiled. Check it any time with
  (cd /tmp && $venv/bin/python -c '$check')   # ends in .so
run it with $venv/bin/svasim, compare with the pure package with
  SVA_FAST_VENV=$venv .venv/bin/python -m pytest -q tests/sim/test_compiled_build.py
  .venv/bin/python scripts/bench_sim.py --installed $venv/bin/python
EOF
