#!/usr/bin/env bash
# Installs Debian's slurm-wlm and munge for the Slurm tests (tests/tests/slurm.rs,
# tests/slurm/cluster.sh) where they are missing. Needs root and the Debian
# mirror; idempotent and quiet on success.
set -euo pipefail
if command -v sbatch > /dev/null && command -v slurmctld > /dev/null && command -v munged > /dev/null; then
  exit 0
fi
if [ "$(id -u)" != 0 ]; then
  echo "slurm-env.sh: Slurm is missing and installing it needs root: apt-get install slurm-wlm munge" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq > /dev/null
apt-get install -y -qq --no-install-recommends slurm-wlm munge > /dev/null
command -v sbatch > /dev/null
