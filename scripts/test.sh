#!/usr/bin/env bash
# Runs every test of maxent on a fresh machine: fetches MuJoCo and the
# Gymnasium assets (scripts/setup.sh), makes the Python env for the parity
# tests (scripts/python-env.sh), builds everything once in the `checked`
# profile (release optimisation with maxent's debug assertions and overflow
# checks: see Cargo.toml), runs the Rust test suite (unit tests, gymnasium
# parity, learning, multi-process actor/learner tests on those binaries:
# distributed, hostile peer, TLS + access control, durability, fuzz), then
# the docker compose cluster test (tests/cluster/run.sh) on the same binaries.
#
# Extra arguments go to `cargo test` (e.g. `scripts/test.sh -p maxent-actor`)
# and then the cluster test is not run (it says so).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
scripts/setup.sh
scripts/python-env.sh
scripts/slurm-env.sh
# Structure and docs: no import circle in any crate, no broken relative link.
python3 scripts/import-graph.py > /dev/null
python3 docs/check-links.py
export MAXENT_PYTHON="$root/.venv/bin/python"
# One build serves the test executables, the multi-process tests' learner
# and actor, and the cluster test's images: the dependencies compile once.
cargo build --profile checked --locked -p maxent-learner -p maxent-actor
export MAXENT_BIN_DIR="$root/target/checked"
cargo test --workspace --locked --profile checked "$@"
if [ $# -gt 0 ]; then
  echo "test.sh: cargo test arguments given; not running the cluster test (tests/cluster/run.sh)" >&2
  exit 0
fi
tests/cluster/run.sh
