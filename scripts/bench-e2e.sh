#!/usr/bin/env bash
# End-to-end learner speed: the distributed run (Hopper-v5, SAC v2, 2 actors +
# evaluator on loopback) for a fixed number of updates per learner
# configuration; updates/s end to end, as a share of `learner bench`, and the
# projected time of 1M env steps. See scripts/bench-e2e.py.
#
#   scripts/bench-e2e.sh [--updates 20000] [--rounds 1] [--config NAME=FLAGS ...] [--json FILE]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
scripts/setup.sh
cargo build --release --locked -p maxent-learner -p maxent-actor >&2
exec python3 scripts/bench-e2e.py "$@"
