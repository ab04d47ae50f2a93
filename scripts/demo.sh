#!/usr/bin/env bash
# The main job on a fresh machine, no hardware, no vcan: set up, then run the paper's two
# scenarios faster than real time (reports and figures in out/).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
mkdir -p out
for s in paper-1 paper-2; do
  .venv/bin/svasim run "$s" --report "out/$s.json" --plot "out/$s.png"
done
echo "reports and figures: out/paper-1.{json,png} out/paper-2.{json,png}"
