#!/usr/bin/env bash
# The main job: set up, build, and run a learner with two actors (and an
# evaluator) on loopback, for Hopper-v5 with SAC, showing the learner's
# progress line. Ctrl-C stops everything (the learner checkpoints first).
#
#   scripts/main.sh [--env ID] [--algo sac|sac-v1|tac] [--port P] [--run NAME] [--actors N] [-- extra learner flags]
#
# Outputs (metrics.csv, status.json, checkpoint, policy.safetensors) go to
# runs/<run>/. Actor logs go to runs/<run>/actor-*.log.
#
# Mutual TLS with access control, on loopback too: credentials for this run
# (a CA, the learner, one certificate per actor id and one for the
# evaluator) are made under runs/<run>/tls/ by `learner certs`, the CA once,
# the 30-day leaves again at every start; each process presents only its
# own. MAXENT_BIN_DIR: run binaries from there instead of building.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
env_id=Hopper-v5 algo=sac port=7447 run=main actors=2
while [ $# -gt 0 ]; do
  case "$1" in
    --env) env_id=$2; shift 2 ;;
    --algo) algo=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --run) run=$2; shift 2 ;;
    --actors) actors=$2; shift 2 ;;
    --) shift; break ;;
    -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
scripts/setup.sh
bin=${MAXENT_BIN_DIR:-target/release}
[ -n "${MAXENT_BIN_DIR:-}" ] || cargo build --release --locked -p maxent-learner -p maxent-actor
out="runs/$run"
pki="$out/tls"
mkdir -p "$out"
ids=()
for i in $(seq 1 "$actors"); do ids+=(--actor-id "a$i"); done
if [ -f "$pki/ca.key" ]; then
  "$bin/learner" certs --out "$pki" --reuse-ca "${ids[@]}" --evaluator-id eval > /dev/null
else
  "$bin/learner" certs --out "$pki" --force "${ids[@]}" --evaluator-id eval > /dev/null
fi
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT INT TERM
for i in $(seq 1 "$actors"); do
  "$bin/actor" --connect "tls/127.0.0.1:$port" --tls "$pki" --run "$run" --id "a$i" \
    --status "$out/actor-$i.json" > "$out/actor-$i.log" 2>&1 &
  pids+=($!)
done
"$bin/actor" --connect "tls/127.0.0.1:$port" --tls "$pki" --run "$run" --id eval --eval \
  --status "$out/eval.json" > "$out/eval.log" 2>&1 &
pids+=($!)
echo "learner on tls/127.0.0.1:$port (credentials in $pki), run '$run', $actors actors + 1 evaluator; outputs in $out (Ctrl-C to stop)"
"$bin/learner" --listen "tls/127.0.0.1:$port" --tls "$pki" --run "$run" --env "$env_id" --algo "$algo" \
  --out "$out" "$@" &
learner=$!
pids+=("$learner")
wait "$learner"
