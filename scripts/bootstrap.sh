#!/usr/bin/env bash
# Create .venv (if missing) and install the project with its dev tools. Idempotent: the install
# is redone only when pyproject.toml changed since the last one.
#
# The first install takes a minute or two (numpy, scipy, matplotlib): every step prints a line
# with the time elapsed, and pip's own lines (each package collected, downloaded, built,
# installed) come through one by one with it. pip's whole output is kept in
# .venv/pip-install.log; SVA_BOOTSTRAP_QUIET=1 prints only the step lines.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
start=$SECONDS
say() { printf '[bootstrap %4ss] %s\n' "$((SECONDS - start))" "$*"; }

if [[ ! -x .venv/bin/python ]]; then
  say "creating .venv with $("$PY" --version 2>&1)"
  "$PY" -m venv .venv
fi
stamp=.venv/.sva-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [[ -f $stamp && $(cat "$stamp") == "$want" ]] && .venv/bin/python -c "import sva" 2>/dev/null; then
  exit 0  # installed from this pyproject.toml: nothing to say (demo.sh calls this every run)
fi

log=.venv/pip-install.log
say "installing sva-twin with its dev tools into .venv (pip install -e '.[dev]'; log: $log)"
# pip prints a line per package as it goes (Collecting, Downloading, Building, Installing);
# each is shown with the elapsed time. Its progress bars draw only on a terminal, so they
# are off here: the lines are the progress.
set +e
.venv/bin/python -m pip install --progress-bar off -e '.[dev]' 2>&1 | tee "$log" |
  while read -r line; do  # read strips the indentation pip gives its sub-steps
    case $line in
      ERROR*|error*) say "  $line" ;;
      Collecting*|Downloading*|Building*|Installing*|Successfully*)
        [[ -n ${SVA_BOOTSTRAP_QUIET:-} ]] || say "  $line" ;;
    esac
  done
status=${PIPESTATUS[0]}
set -e
if [[ $status != 0 ]]; then
  say "pip failed (exit status $status); the last lines of $log:"
  tail -n 20 "$log" >&2
  exit "$status"
fi
.venv/bin/python -c "import sva"
echo "$want" > "$stamp"
say "done: .venv/bin has svasim, svanode, svamaster, svahub"
