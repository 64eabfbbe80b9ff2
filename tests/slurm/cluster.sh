#!/usr/bin/env bash
# A one-node Slurm cluster for maxent's Slurm tests (tests/tests/slurm.rs),
# private to DIR: its own munge key and socket, slurm.conf, state, spool,
# logs and ports; nothing of the machine's own Slurm or munge is used.
#
#   tests/slurm/cluster.sh start DIR    starts munged, slurmctld and slurmd; waits until the node is idle
#   tests/slurm/cluster.sh stop DIR     stops them (and every job) and removes nothing
#
# Clients use it with SLURM_CONF=DIR/slurm.conf. Needs root (the daemons
# run as root, without systemd) and Debian's slurm-wlm and munge
# (scripts/slurm-env.sh installs them). The configuration is what the
# project's machines are known to run: proctrack/linuxproc, task/none,
# select/cons_tres, one node of nproc CPUs, one partition (`main`).
set -euo pipefail
cmd=${1:?start or stop}; dir=${2:?the cluster directory}
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
case $cmd in
  start)
    for b in munged mungekey slurmctld slurmd sbatch sinfo; do
      command -v "$b" > /dev/null || { echo "cluster.sh: $b is missing: run scripts/slurm-env.sh" >&2; exit 2; }
    done
    [ "$(id -u)" = 0 ] || { echo "cluster.sh: the Slurm daemons run as root here (start the tests as root)" >&2; exit 2; }
    mkdir -p "$dir/munge" "$dir/state" "$dir/spool"
    chmod 711 "$dir/munge"
    [ -f "$dir/munge/munge.key" ] || mungekey --create --keyfile "$dir/munge/munge.key"
    munged --force -S "$dir/munge/munge.sock" --key-file="$dir/munge/munge.key" \
      --log-file="$dir/munge/munged.log" --pid-file="$dir/munge/munged.pid" --seed-file="$dir/munge/munged.seed"
    free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
    host=$(hostname -s)
    cat > "$dir/slurm.conf" <<CONF
ClusterName=maxenttest
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$dir/munge/munge.sock
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldPort=$(free_port)
SlurmdPort=$(free_port)
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
JobRequeue=1
KillWait=30
InactiveLimit=0
MinJobAge=300
NodeName=$host NodeAddr=127.0.0.1 CPUs=$(nproc) State=UNKNOWN
PartitionName=main Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
    export SLURM_CONF=$dir/slurm.conf
    slurmctld -i -f "$dir/slurm.conf"
    slurmd -f "$dir/slurm.conf"
    for _ in $(seq 100); do
      if sinfo -h -o %t 2>/dev/null | grep -qx idle; then echo "cluster.sh: one-node Slurm cluster up (SLURM_CONF=$dir/slurm.conf)"; exit 0; fi
      sleep 0.2
    done
    echo "cluster.sh: the node did not come up; logs in $dir" >&2
    tail -5 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
    exit 1
    ;;
  stop)
    export SLURM_CONF=$dir/slurm.conf
    [ -f "$dir/slurm.conf" ] && scancel --full --signal=KILL -u root 2>/dev/null || true
    for p in slurmd slurmctld; do
      [ -f "$dir/$p.pid" ] && kill "$(cat "$dir/$p.pid")" 2>/dev/null || true
    done
    [ -f "$dir/munge/munged.pid" ] && kill "$(cat "$dir/munge/munged.pid")" 2>/dev/null || true
    for _ in $(seq 50); do
      alive=0
      for f in "$dir/slurmd.pid" "$dir/slurmctld.pid" "$dir/munge/munged.pid"; do
        [ -f "$f" ] && kill -0 "$(cat "$f")" 2>/dev/null && alive=1
      done
      [ $alive = 0 ] && break
      sleep 0.1
    done
    echo "cluster.sh: stopped"
    ;;
  *) echo "usage: $0 start|stop DIR" >&2; exit 2 ;;
esac
