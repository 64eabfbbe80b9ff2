#!/usr/bin/env bash
# Runs every test of maxent on a fresh machine: fetches MuJoCo and the
# Gymnasium assets (scripts/setup.sh), makes the Python env for the parity
# tests (scripts/python-env.sh), builds the release binaries, runs the Rust
# test suite (unit tests, gymnasium parity, learning, multi-process
# actor/learner tests on the release binaries: distributed, hostile peer,
# TLS + access control, durability, fuzz), then the docker compose cluster
# test (tests/cluster/run.sh).
#
# Extra arguments go to `cargo test` (e.g. `scripts/test.sh -p maxent-actor`)
# and then the cluster test is not run (it says so).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
scripts/setup.sh
scripts/python-env.sh
export MAXENT_PYTHON="$root/.venv/bin/python"
# The multi-process tests run the release binaries (the learner updates ~3x
# faster than in the test profile); the cluster test's images use them too.
cargo build --release --locked -p maxent-learner -p maxent-actor
export MAXENT_BIN_DIR="$root/target/release"
cargo test --workspace --locked "$@"
if [ $# -gt 0 ]; then
  echo "test.sh: cargo test arguments given; not running the cluster test (tests/cluster/run.sh)" >&2
  exit 0
fi
tests/cluster/run.sh
