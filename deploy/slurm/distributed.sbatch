#!/bin/bash
# A distributed maxent run as one Slurm job: the learner on the job's first
# node, MAXENT_ACTORS actors and one evaluator spread over its nodes (the
# learner's node last), each a job step of its own (`srun --overlap`), all
# speaking mutual TLS with credentials made for this job (`learner certs`,
# the learner node's host name as its SAN, one certificate per process).
# The learner ends the job: at --max-updates, or on the SIGTERM Slurm sends
# before the time limit (`--signal`), after which it checkpoints (with the
# buffer: resubmit with MAXENT_RESUME=1 to go on).
#
#   MAXENT_BIN=/shared/maxent/target/release sbatch deploy/slurm/distributed.sbatch
#   MAXENT_BIN=... MAXENT_ENV=Walker2d-v5 MAXENT_ACTORS=16 sbatch --nodes=4 deploy/slurm/distributed.sbatch
#
# Environment (all optional but MAXENT_BIN):
#   MAXENT_BIN           directory of the learner and actor binaries, on a filesystem every node sees
#   MAXENT_ENV           the env (default Hopper-v5)
#   MAXENT_ACTORS        actor processes (default 2); MAXENT_ACTOR_ENVS envs each (default 1)
#   MAXENT_RUN           run name (default slurm-<job id>)
#   MAXENT_OUT           output directory (default $PWD/runs/<run>; credentials in <out>/tls)
#   MAXENT_PORT          the learner's TLS port (default 7447)
#   MAXENT_LEARNER_ARGS  more learner flags (e.g. "--max-updates 1000000 --algo tac")
#   MAXENT_ACTOR_ARGS    more actor flags
#   MAXENT_RESUME        1: resume the learner from <out> (same run name and out)
#SBATCH --job-name=maxent-distributed
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=4
#SBATCH --signal=B:TERM@120
#SBATCH --output=maxent-%j.out
set -euo pipefail
: "${MAXENT_BIN:?set MAXENT_BIN to the directory of the learner and actor binaries (on a filesystem every node sees)}"
env_id=${MAXENT_ENV:-Hopper-v5}
actors=${MAXENT_ACTORS:-2}
run=${MAXENT_RUN:-slurm-${SLURM_JOB_ID}}
out=${MAXENT_OUT:-$PWD/runs/$run}
port=${MAXENT_PORT:-7447}
mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
learner_host=${nodes[0]}
mkdir -p "$out"
ids=()
for i in $(seq 0 $((actors - 1))); do ids+=(--actor-id "a$i"); done
if [ ! -f "$out/tls/ca.pem" ]; then
  "$MAXENT_BIN/learner" certs --out "$out/tls" --san "$learner_host" "${ids[@]}" --evaluator-id ev
fi
resume=()
if [ "${MAXENT_RESUME:-0}" = 1 ] && [ -f "$out/learner.safetensors" ]; then resume=(--resume "$out"); fi
echo "maxent: job $SLURM_JOB_ID, learner on $learner_host:$port, $actors actors on ${nodes[*]}, env $env_id, out $out"
# shellcheck disable=SC2086 # MAXENT_*_ARGS are lists of flags
srun --overlap -N1 -n1 -w "$learner_host" "$MAXENT_BIN/learner" --listen "tls/0.0.0.0:$port" --tls "$out/tls" \
  --env "$env_id" --run "$run" --out "$out" --checkpoint-buffer "${resume[@]}" ${MAXENT_LEARNER_ARGS:-} &
learner_pid=$!
# The learner's node takes the last actors (the other nodes first).
place() { local n=${#nodes[@]}; if [ "$n" -gt 1 ]; then echo "${nodes[$((1 + $1 % (n - 1)))]}"; else echo "${nodes[0]}"; fi; }
steps=()
for i in $(seq 0 $((actors - 1))); do
  srun --overlap -N1 -n1 -w "$(place "$i")" "$MAXENT_BIN/actor" --connect "tls/$learner_host:$port" --tls "$out/tls" \
    --run "$run" --id "a$i" --envs "${MAXENT_ACTOR_ENVS:-1}" ${MAXENT_ACTOR_ARGS:-} &
  steps+=($!)
done
srun --overlap -N1 -n1 -w "$(place "$actors")" "$MAXENT_BIN/actor" --connect "tls/$learner_host:$port" --tls "$out/tls" \
  --run "$run" --id ev --eval &
steps+=($!)
stop() { kill -TERM "$learner_pid" 2>/dev/null || true; }
trap stop TERM INT
# Until the learner ends (its --max-updates, or a TERM: it checkpoints first).
while kill -0 "$learner_pid" 2>/dev/null; do wait "$learner_pid" || true; done
kill -TERM "${steps[@]}" 2>/dev/null || true
wait || true
echo "maxent: learner done; outputs in $out"
