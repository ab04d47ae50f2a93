#!/usr/bin/env bash
# Create .venv (if missing) and install the project with its dev tools. Idempotent: the install
# is redone only when pyproject.toml changed since the last one.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [[ ! -x .venv/bin/python ]]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.sva-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [[ ! -f $stamp || $(cat "$stamp") != "$want" ]] || ! .venv/bin/python -c "import sva" 2>/dev/null; then
  .venv/bin/python -m pip install -q -e '.[dev]' 2>&1 | grep -v -i -E "warning|^\s*$" || true
  .venv/bin/python -c "import sva" 
  echo "$want" > "$stamp"
fi
