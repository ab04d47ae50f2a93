#!/usr/bin/env bash
# The main job on a fresh machine (no hardware, no vcan):
#   1. the paper's two scenarios with svasim (reports and figures in out/);
#   2. a loopback CAN hub, one svanode (4x real time, test mode) and svamaster driving it:
#      open/close cycles, a position-sensor fault (0 V) with the twin taking over, recovery.
#
# Every step prints a numbered line with the time since the start ("-- step 7 [41 s]: ..."),
# so a slow step shows which one it is; steps added later use step() too.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
steps=0
step() { steps=$((steps + 1)); echo; echo "-- step $steps [$((SECONDS - start)) s]: $*"; }
section() { echo; echo "== $*"; }

step "bootstrap: .venv with the project installed (the first time: a minute or two)"
scripts/bootstrap.sh
BIN=.venv/bin
mkdir -p out

section "1. svasim: the paper's scenarios, faster than real time"
for s in paper-1 paper-2; do
  step "svasim run $s (reports and figures in out/)"
  "$BIN/svasim" run "$s" --report "out/$s.json" --plot "out/$s.png"
done

section "2. svanode + svamaster on a loopback hub"
pids=()
cleanup() {
  local status=$?
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
  echo
  echo "demo: $steps steps in $((SECONDS - start)) s (exit status $status)"
}
trap cleanup EXIT
step "svahub on a free loopback port"
"$BIN/svahub" --port 0 > out/hub.url 2> out/hub.log &
pids+=($!)
for _ in $(seq 100); do [[ -s out/hub.url ]] && break; sleep 0.1; done
URL=$(head -n1 out/hub.url)
[[ $URL == ws://127.0.0.1:* ]] || { echo "hub did not start (see out/hub.log)"; exit 1; }
echo "hub: $URL"
step "svanode 0x20 on the hub (4x real time, test mode)"
"$BIN/svanode" --bus "$URL" --node-id 0x20 --speed 4 --test-mode -q > out/node.log 2>&1 &
pids+=($!)
for _ in $(seq 300); do grep -q "^svanode: node" out/node.log && break; sleep 0.1; done
grep -q "^svanode: node" out/node.log || { echo "node did not start (see out/node.log)"; exit 1; }
head -n1 out/node.log
M=("$BIN/svamaster" --bus "$URL" --node-id 0x20 --timeout 60)

step "status of the fresh node"
"${M[@]}" status
for i in 1 2; do
  step "cycle $i: open, then close"
  "${M[@]}" open
  "${M[@]}" close
done
step "a refused command: close while closed (exit status 3 with the device's reason)"
"${M[@]}" close || echo "(svamaster exit status $?)"

step "the position sensor fails: 0 V (it reads -30 deg); the twin takes over at once"
"${M[@]}" fault inject --sensor position --kind ZERO_VOLT
"${M[@]}" status
step "open on the twin's position, live from the PDOs (the valve still reaches its target)"
"${M[@]}" open --no-wait
"${M[@]}" monitor --duration 2.5
step "close and open again, on the twin"
"${M[@]}" close
"${M[@]}" open
"${M[@]}" status

step "clear the fault: back to the sensor after the recovery time (5 s simulated)"
"${M[@]}" fault clear --sensor position
sleep 1.0
"${M[@]}" status

step "emergency shutdown, then preload the spring again"
"${M[@]}" esd
"${M[@]}" preload
"${M[@]}" status --json > out/status.json
echo "final status: out/status.json"
