#!/usr/bin/env bash
# Scaling on this machine: a learner with 1 to 64 actor processes on
# loopback (Hopper-v5, SAC v2, one env per actor, the default rate limiter).
# Per actor count: env steps/s, learner updates/s (and as a share of
# `learner bench` in the same run), weight broadcast publication -> applied
# p50/p99, policy lag, learner and actor memory. See scripts/bench-scaling.py.
#
#   scripts/bench-scaling.sh [--seconds 60] [--actors "1 2 4 8 16 32 64"] [--actor-mode client|peer] [--matmul f32|bf16|amx] [--learner-args "--broadcast-dtype f16"] [--json FILE]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
scripts/setup.sh
cargo build --release --locked -p maxent-learner -p maxent-actor >&2
exec python3 scripts/bench-scaling.py "$@"
