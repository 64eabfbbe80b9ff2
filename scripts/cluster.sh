#!/usr/bin/env bash
# The local cluster: builds the images from this checkout and brings up a
# learner and N actors with docker compose (deploy/compose.yaml), pulling
# no image. Settings: deploy/.env or the environment (README, "Local
# cluster").
#
#   scripts/cluster.sh [--actors N] [--foreground | --build-only]
#
# Steps: scripts/setup.sh (MuJoCo + Gymnasium XMLs into .deps/), cargo build
# --release of learner and actor (skipped when MAXENT_BIN_DIR names built
# binaries: the cluster test's case), deploy/build.sh (stage the binaries,
# import the base image maxent-base:local, build maxent-learner:local and
# maxent-actor:local), then `up -d` of the learner and the actor services
# actor-1 .. actor-N (N <= 8, each with its own certificate) and it follows the
# learner's log (Ctrl-C stops following; the cluster keeps running). With
# --foreground, `up` stays attached and Ctrl-C stops the cluster (the
# learner checkpoints on the way out).
#
#   deploy/compose.sh ps                         # what runs
#   deploy/compose.sh up -d --no-build actor-3 actor-4   # two more actors
#   deploy/compose.sh down                       # stop (keeps the volume: the next up resumes)
#   deploy/compose.sh down -v                    # stop and delete checkpoints and metrics
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
actors=${MAXENT_ACTORS:-2}
mode=detach
usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
  case $1 in
    --actors) actors=$2; shift 2 ;;
    --actors=*) actors=${1#*=}; shift ;;
    --foreground) mode=foreground; shift ;;
    --build-only) mode=build; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "cluster.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
case $actors in ''|*[!0-9]*) echo "cluster.sh: --actors takes a number" >&2; exit 2 ;; esac
if [ "$actors" -lt 1 ] || [ "$actors" -gt 8 ]; then
  echo "cluster.sh: --actors takes 1 to 8 (one service and certificate each); for more, the shared-certificate replicas: MAXENT_SHARED_ACTOR_CERT=1 deploy/compose.sh --profile shared-cert up -d --no-build --scale actor=N (docs/cluster.md)" >&2
  exit 2
fi
services="learner"
for n in $(seq 1 "$actors"); do services="$services actor-$n"; done

t0=$(date +%s)
scripts/setup.sh
if [ -n "${MAXENT_BIN_DIR:-}" ]; then
  # The binaries were built already (scripts/test.sh's build, for the cluster test).
  echo "cluster.sh: using the binaries in $MAXENT_BIN_DIR" >&2
else
  cargo build --release --locked -p maxent-learner -p maxent-actor
fi
t1=$(date +%s)
deploy/build.sh
t2=$(date +%s)
echo "cluster.sh: built in $((t2 - t0)) s (cargo and set-up $((t1 - t0)) s, images $((t2 - t1)) s)" >&2
[ "$mode" = build ] && exit 0

if [ "$mode" = foreground ]; then
  # shellcheck disable=SC2086 # a list of services
  exec deploy/compose.sh up --no-build $services
fi
# shellcheck disable=SC2086 # a list of services
deploy/compose.sh up -d --no-build $services
echo "cluster.sh: up with $actors actors; following the learner's log (Ctrl-C stops following, not the cluster; deploy/compose.sh down stops it)" >&2
exec deploy/compose.sh logs -f learner
