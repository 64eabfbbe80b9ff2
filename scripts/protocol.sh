#!/usr/bin/env bash
# The long experiment protocol (issue 24): its grids, as one queue, in
# the background at the lowest CPU and I/O priority, resumable across kills
# and sessions.
#
#   scripts/protocol.sh start     build (release), copy the binaries aside, resume every grid in the background
#   scripts/protocol.sh status    where each cell is (env steps, last evaluation; time left for a running one)
#   scripts/protocol.sh sync      copy each cell's metrics.csv, meta.json and provenance into docs/results/protocol/
#   scripts/protocol.sh stop      SIGTERM: running cells checkpoint and stop; `start` resumes them
#
# Where things live:
# - $MAXENT_PROTOCOL_HOME (default ~/.local/share/maxent/protocol), outside
#   the work tree: the runs with their checkpoints (the replay buffer is in
#   them: 0.1-1 GB a cell), the binaries each start runs (bin/<commit>/,
#   with libmujoco beside them), the driver's log.
# - docs/results/protocol/ (committed): each cell's metrics.csv, meta.json,
#   provenance.jsonl and done marker, copied by `sync` (the driver syncs
#   every 10 minutes); resumes.jsonl, one line per `start` (time, commit,
#   dirty tree or not, CPU).
#
# A start runs its own copy of the binaries, so rebuilding the work tree
# never changes a running cell; every resume records its commit. If the
# checkpoints are gone (a new machine), the cells start again from step 0
# and their committed curves are overwritten by the new ones as they grow:
# git history keeps the old ones.
set -euo pipefail
main() {
root=$(cd "$(dirname "$0")/.." && pwd)
home=${MAXENT_PROTOCOL_HOME:-$HOME/.local/share/maxent/protocol}
if [ "${1:-}" = _drive ]; then
  # The copy in bin/<commit>/: its grids beside it, results into the work tree's folder.
  root=$(dirname "$0"); results=$MAXENT_PROTOCOL_RESULTS
else
  results=$root/docs/results/protocol
fi
cd "$root"
# The protocol: issue 27's options (n-step 3, --normalize-obs) on Hopper at
# 300k first (the last thing that issue waits for: six cells, about three
# quiet hours at two a time), then issue 24's order: (a) SAC v2 at 1M, the
# HalfCheetah question (item 4) at 300k, (b) seed 001's SAC v1 and
# REINFORCE at 1M, (c) the Hopper ablations at 300k, then the critics at
# 1e-3 on Hopper, Walker2d and Ant at 300k (whether `--q-lr` should default to it).
GRIDS=(
  experiments/issue27-hopper-300k.toml
  experiments/benchmark-sac-v2.toml
  experiments/halfcheetah-gap.toml
  experiments/seed001-sac-v1.toml
  experiments/seed001-reinforce.toml
  experiments/protocol-hopper-300k.toml
  experiments/critic-lr-300k.toml
)
# Which grids a session's machine runs first. The checkpoints stay on the
# machine that wrote them and a session's machine is new, so a cell only
# counts if it finishes within one session (~3 h). Two one-thread cells at
# once do about 100 updates/s each on the AMD EPYCs (fp32): a 300k cell in
# ~50 min, a 1M cell in ~2.8 h, which a session does not hold. The AMX
# Xeons do 270-360 a cell (bf16): 1M in about an hour. The Zen 5 EPYCs
# (AVX-512 BF16, no AMX) did 166 a cell in bf16 with the two cells sharing
# one core beside two PyTorch runs (2026-12-24); with a core each, two at
# once, 1M env steps of Hopper or HalfCheetah took 54-59 min a cell (stop
# 38), Walker2d 84 min beside a session's builds and benchmarks (stop 39);
# REINFORCE's 1M cells take 4.5-6 min. So a machine with bf16 instructions (AMX
# or AVX512-BF16) runs the 1M grids first (only it can finish them), any
# other the grids of at most 300k env steps first; each in the order of
# GRIDS. URGENT grids run first on any machine: an open issue waits for
# them (none now: issue 27's grid is done). MAXENT_PROTOCOL_FIRST=short
# (or long) overrides the CPU's choice, e.g. for a session's last hour,
# when a 1M cell would not finish and 300k ones would.
URGENT=()
BF16=false; grep -qwE 'amx_bf16|avx512_bf16' /proc/cpuinfo && BF16=true
case ${MAXENT_PROTOCOL_FIRST:=auto} in
  auto) if $BF16; then FIRST=long; else FIRST=short; fi ;;
  short|long) FIRST=$MAXENT_PROTOCOL_FIRST ;;
  *) echo "protocol: MAXENT_PROTOCOL_FIRST is auto, short or long, not '$MAXENT_PROTOCOL_FIRST'" >&2; exit 2 ;;
esac
grid_steps() { sed -n 's/^steps *= *\([0-9]*\).*/\1/p' "$1" | head -1; }
session_order() {
  local g long_first=false
  [ "$FIRST" = long ] && long_first=true
  for g in "${URGENT[@]}"; do echo "$g"; done
  rest() { for g in "${GRIDS[@]}"; do case " ${URGENT[*]} " in *" $g "*) ;; *) echo "$g" ;; esac; done; }
  if $long_first; then
    for g in $(rest); do [ "$(grid_steps "$g")" -gt 300000 ] && echo "$g"; done
    for g in $(rest); do [ "$(grid_steps "$g")" -le 300000 ] && echo "$g"; done
  else
    for g in $(rest); do [ "$(grid_steps "$g")" -le 300000 ] && echo "$g"; done
    for g in $(rest); do [ "$(grid_steps "$g")" -gt 300000 ] && echo "$g"; done
  fi
  return 0
}
# Cells at once: one per core (each cell trains on one thread).
PARALLEL=${MAXENT_PROTOCOL_PARALLEL:-$(nproc)}
# Cells at once in the grids past 300k env steps. Without bf16 two such
# cells at once do not finish in a session; one cell alone does on two real
# cores: its `--threads auto` then runs the twin critics on two threads
# where that pays (AMD Zen 3: 206 against 137 updates/s, fp32), 1M env steps
# in about 1.5 h. With bf16, two at once, as the short grids.
if $BF16; then
  LONG_PARALLEL=${MAXENT_PROTOCOL_LONG_PARALLEL:-$PARALLEL}
else
  LONG_PARALLEL=${MAXENT_PROTOCOL_LONG_PARALLEL:-1}
fi

# seed 001's grids share cells (SAC v1 alpha 0.2 on Hopper): one output directory.
out_name() { case "$1" in seed001-*) echo seed001 ;; *) echo "$1" ;; esac; }
grid_name() { sed -n 's/^name *= *"\(.*\)".*/\1/p' "$1" | head -1; }

# The env step of a metrics.csv's last row (0 without one).
last_step() {
  local n
  n=$(tail -n 1 "$1" 2>/dev/null | cut -d, -f1)
  case $n in ''|*[!0-9]*) echo 0 ;; *) echo "$n" ;; esac
}

sync_results() {
  [ -d "$home/runs" ] || return 0
  local d g c
  for d in "$home"/runs/*/*/; do
    [ -f "$d/metrics.csv" ] || continue
    g=$(basename "$(dirname "$d")"); c=$(basename "$d")
    # A cell restarted from 0 on a new machine (its checkpoint stayed on the
    # old one) does not replace a committed curve that reached further: the
    # committed files stay until the new run passes them.
    if [ "$(last_step "$d/metrics.csv")" -lt "$(last_step "$results/$g/$c/metrics.csv")" ]; then
      continue
    fi
    mkdir -p "$results/$g/$c"
    for f in metrics.csv timing.csv meta.json provenance.jsonl done; do
      [ -f "$d/$f" ] && cp -p "$d/$f" "$results/$g/$c/$f.tmp" && mv "$results/$g/$c/$f.tmp" "$results/$g/$c/$f"
    done
  done
  return 0
}

# On a new machine (no runs here), a cell that finished in an earlier
# session and whose files are committed (done marker included) is put back
# into the runs folder, so `learner experiment` skips it instead of running
# it again from step 0. Unfinished cells have no checkpoint here: they start
# again from 0.
restore_done() {
  local d g c
  for d in "$results"/*/*/; do
    [ -f "$d/done" ] || continue
    g=$(basename "$(dirname "$d")"); c=$(basename "$d")
    case $g in peer-*) continue ;; esac  # imported peer runs, not cells
    [ -f "$home/runs/$g/$c/done" ] && continue
    mkdir -p "$home/runs/$g/$c"
    cp -p "$d"/* "$home/runs/$g/$c/"
    echo "protocol: $g/$c finished in an earlier session; kept (not rerun)"
  done
  return 0
}

running_pid() {
  local pid
  pid=$(cat "$home/driver.pid" 2>/dev/null) || return 1
  kill -0 "$pid" 2>/dev/null && echo "$pid"
}

cpu_json() {
  local model id feats=""
  model=$(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -1)
  for f in amx_bf16 avx512_bf16 avx512f avx2; do grep -qw "$f" /proc/cpuinfo && feats="$feats\"$f\","; done
  # vendor, family, model, stepping: a VM's "AMD EPYC" names a Zen 3 and a Zen 5 alike
  id=$(awk -F': *' '/^vendor_id/&&!v{v=$2} /^cpu family/&&!f{f=$2} /^model[[:space:]]*:/&&!m{m=$2} /^stepping/&&!s{s=$2}
         END{if(v!=""&&f!=""&&m!="") printf "%s family %s model %s%s", v, f, m, (s!=""?" stepping " s:""); else printf "unknown"}' /proc/cpuinfo)
  printf '{"model":"%s","id":"%s","cores":%s,"threads_per_core":%s,"features":[%s]}' \
    "$model" "$id" "$(nproc)" "$(lscpu 2>/dev/null | sed -n 's/^Thread(s) per core: *//p' | head -1 || echo 1)" "${feats%,}"
}

case "${1:-}" in
  start)
    if pid=$(running_pid); then echo "protocol: already running (driver pid $pid); scripts/protocol.sh status" >&2; exit 0; fi
    scripts/setup.sh
    cargo build --release --locked -p maxent-learner -p maxent-actor  # both: one feature set, no rebuild
    commit=$(git rev-parse HEAD)
    dirty=false; git diff --quiet HEAD -- learner proto env net actor Cargo.toml Cargo.lock || dirty=true
    bin="$home/bin/$commit"; $dirty && bin="$home/bin/$commit-dirty-$(date -u +%Y%m%dT%H%M%SZ)"
    mkdir -p "$bin" "$home/runs" "$results"
    restore_done
    cp target/release/learner "$bin/learner.tmp" && mv "$bin/learner.tmp" "$bin/learner"
    cp -L .deps/mujoco/libmujoco.so* "$bin/" 2>/dev/null || true
    printf '{"time":"%s","commit":"%s","dirty":%s,"cpu":%s,"parallel":%s,"long_parallel":%s,"first":"%s"}\n' \
      "$(date -u +%FT%TZ)" "$commit" "$dirty" "$(cpu_json)" "$PARALLEL" "$LONG_PARALLEL" "$FIRST" >> "$results/resumes.jsonl"
    # The driver runs from a copy of this script and of the grids (bash reads
    # a script as it goes: an edit of the work tree's copy must not reach a
    # running driver); setsid (its own process group, so `stop` reaches
    # every cell), nice 19 and idle I/O class (builds and tests come first).
    cp "$0" "$bin/protocol.sh"
    mkdir -p "$bin/experiments" && cp "${GRIDS[@]}" "$bin/experiments/"
    rm -f "$home/driver.pid"
    ( cd "$bin" && MAXENT_PROTOCOL_RESULTS="$results" setsid -f nohup nice -n 19 ionice -c 3 "$bin/protocol.sh" _drive "$bin" >> "$home/driver.log" 2>&1 < /dev/null )
    for _ in $(seq 50); do [ -s "$home/driver.pid" ] && break; sleep 0.1; done
    echo "protocol: started (driver pid $(cat "$home/driver.pid"), binaries $bin); log $home/driver.log"
    ;;
  _drive)
    bin=$2
    echo $$ > "$home/driver.pid"
    # setsid made a new session, so with the kernel's autogroup scheduling
    # its nice 19 counts only against itself: two cells took 53% of a core
    # each beside a nice-0 build that got 40%. Its autogroup gets nice 19
    # too (inherited by every cell), where the kernel has autogroups.
    if [ -w /proc/self/autogroup ]; then echo 19 > /proc/self/autogroup 2>/dev/null || true; fi
    # Hold no descriptor of whoever started us (a pipe kept open would keep `start | tail` waiting).
    for fd in /proc/$$/fd/*; do
      fd=${fd##*/}
      if [ "$fd" -gt 2 ] && [ "$fd" -lt 255 ]; then eval "exec $fd>&-" 2>/dev/null || true; fi
    done
    export LD_LIBRARY_PATH="$bin${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    stop=0
    trap 'stop=1; kill -TERM "${exp:-}" 2>/dev/null || true' TERM INT
    # The syncer takes its sleep with it when it is killed (an orphaned
    # sleep would hold the driver's output open for up to 10 minutes).
    ( trap 'kill "${nap:-}" 2>/dev/null; exit 0' TERM
      while :; do sleep 600 & nap=$!; wait "$nap"; sync_results; done ) &
    syncer=$!
    mapfile -t order < <(session_order)
    echo "$(date -u +%FT%TZ) grids in this order: ${order[*]}"
    # One queue across the grids (`learner experiment A B ...`): a grid's
    # last cell runs beside the next grid's first instead of leaving a core
    # idle. Each grid's copy names its output directory (`out`).
    # Where the long grids run fewer cells at once (LONG_PARALLEL), the
    # queue splits where the session's order changes from one kind to the other.
    mkdir -p "$bin/queue"
    files=(); pars=()
    for g in "${order[@]}"; do
      name=$(grid_name "$g")
      { printf 'out = "%s"\n' "$home/runs/$(out_name "$name")"; cat "$g"; } > "$bin/queue/$name.toml"
      files+=("$bin/queue/$name.toml")
      if [ "$(grid_steps "$g")" -gt 300000 ]; then pars+=("$LONG_PARALLEL"); else pars+=("$PARALLEL"); fi
    done
    i=0
    while [ "$i" -lt "${#files[@]}" ] && [ "$stop" = 0 ]; do
      par=${pars[$i]}; queue=()
      while [ "$i" -lt "${#files[@]}" ] && [ "${pars[$i]}" = "$par" ]; do queue+=("${files[$i]}"); i=$((i + 1)); done
      echo "$(date -u +%FT%TZ) grids$(printf ' %s' "${queue[@]##*/}") as one queue, $par cells at a time, with $bin"
      "$bin/learner" experiment "${queue[@]}" --parallel "$par" &
      exp=$!
      wait "$exp" || true
      wait "$exp" 2>/dev/null || true
    done
    kill "$syncer" 2>/dev/null || true
    sync_results
    echo "$(date -u +%FT%TZ) driver ends (stopped: $stop)"
    ;;
  status)
    if pid=$(running_pid); then echo "driver: running (pid $pid)"; else echo "driver: not running"; fi
    [ -d "$home/runs" ] || { echo "no runs yet in $home"; exit 0; }
    for d in "$home"/runs/*/*/; do
      [ -f "$d/metrics.csv" ] || continue
      step=$(tail -1 "$d/metrics.csv" | cut -d, -f1)
      ev=$(awk -F, 'NR==1{for(i=1;i<=NF;i++) if($i=="charts/eval_return") c=i; next} c && $c!="" {e=$c; s=$1} END{if(e!="") printf "%s @ %s", e, s}' "$d/metrics.csv")
      # Time left, for a cell not done: its steps to go at the rate of its last
      # 10k env steps (timing.csv: env step, ..., wall-clock seconds).
      left=""
      if [ ! -f "$d/done" ] && [ -f "$d/timing.csv" ]; then
        total=$(sed -n 's/.*"steps":\([0-9]*\).*/\1/p' "$d/provenance.jsonl" 2>/dev/null | tail -1)
        left=$(tail -n 11 "$d/timing.csv" | awk -F, -v total="${total:-0}" '
          $1 ~ /^[0-9]+$/ { n++; s[n] = $1; w[n] = $NF }
          END { if (n >= 2 && w[n] > w[1] && total > s[n]) { r = (s[n] - s[1]) / (w[n] - w[1]);
                  printf "  (~%d min left at %d steps/s)", (total - s[n]) / r / 60 + 0.5, r } }')
      fi
      printf '%-62s %8s steps  %s%s%s\n' "$(basename "$(dirname "$d")")/$(basename "$d")" "$step" "${ev:+eval $ev}" "$([ -f "$d/done" ] && echo '  (done)')" "$left"
    done
    ;;
  sync) sync_results; echo "protocol: synced into ${results#"$root"/}" ;;
  stop)
    if pid=$(running_pid); then kill -TERM "$pid"; echo "protocol: stopping (cells checkpoint first)"; else echo "protocol: not running"; fi
    ;;
  *) sed -n '2,9p' "$0"; exit 2 ;;
esac
}
# One function, parsed whole before it runs.
main "$@"
exit $?
