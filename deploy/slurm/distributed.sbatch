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
#   MAXENT_PORT          the learner's TLS port (default 20000 + job id mod 20000: two jobs on a node do not collide)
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
port=${MAXENT_PORT:-$((20000 + SLURM_JOB_ID % 20000))}
[ "$actors" -ge 1 ] || { echo "maxent: MAXENT_ACTORS must be at least 1" >&2; exit 2; }
mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
learner_host=${nodes[0]}
mkdir -p "$out"
ids=()
for i in $(seq 0 $((actors - 1))); do ids+=(--actor-id "a$i"); done
# Certificates for this job's learner node and actors (a resumed job may land
# elsewhere or have more actors): made anew each job, under the run's CA once it has one.
reuse=()
if [ -f "$out/tls/ca.pem" ]; then reuse=(--reuse-ca); fi
"$MAXENT_BIN/learner" certs --out "$out/tls" --san "$learner_host" "${ids[@]}" --evaluator-id ev ${reuse[@]+"${reuse[@]}"}
resume=()
if [ "${MAXENT_RESUME:-0}" = 1 ]; then
  [ -f "$out/learner.safetensors" ] || { echo "maxent: MAXENT_RESUME=1 but $out has no checkpoint (set MAXENT_RUN/MAXENT_OUT to the earlier job's)" >&2; exit 2; }
  resume=(--resume "$out")
fi
echo "maxent: job $SLURM_JOB_ID, learner on $learner_host:$port, $actors actors on ${nodes[*]}, env $env_id, out $out"
# shellcheck disable=SC2086 # MAXENT_*_ARGS are lists of flags
srun --overlap -N1 -n1 -c "${SLURM_CPUS_PER_TASK:-1}" -w "$learner_host" "$MAXENT_BIN/learner" --listen "tls/0.0.0.0:$port" --tls "$out/tls" \
  --env "$env_id" --run "$run" --out "$out" --checkpoint-buffer ${resume[@]+"${resume[@]}"} ${MAXENT_LEARNER_ARGS:-} &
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
# Slurm's warning before the time limit (or scancel --batch) reaches this
# shell: SIGTERM goes to the steps' processes themselves (srun would SIGKILL
# its tasks if signalled), so the learner checkpoints before it stops.
stop() { scancel --signal=TERM "$SLURM_JOB_ID" 2>/dev/null || true; }
trap stop TERM INT
# Until the learner ends (its --max-updates, or a TERM: it checkpoints first).
rc=0
while kill -0 "$learner_pid" 2>/dev/null; do
  if wait "$learner_pid"; then rc=0; else rc=$?; fi
done
kill -TERM "${steps[@]}" 2>/dev/null || true
wait || true
echo "maxent: learner done (exit $rc); outputs in $out"
exit "$rc"
