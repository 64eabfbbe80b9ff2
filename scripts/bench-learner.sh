#!/usr/bin/env bash
# SAC v2 updates per second on CPU: the Rust learner's two engines
# (`learner bench --engine fast|candle`; the fast one also with
# `--matmul amx`, bf16 operands on AMX, where the CPU has AMX, else
# `--matmul avx512-bf16` where it has AVX-512 BF16) vs the same
# update in PyTorch (tests/bench/torch_sac_update.py; also with
# `--autocast-bf16`, its own bf16 path), at Hopper sizes
# (obs 11, act 3, batch 256, 256 x 256 hidden). A benchmark, not a test: it
# checks no targets, it prints a table.
#
#   scripts/bench-learner.sh [--rounds R] [--updates N] [--threads "1 2"] [--keep FILE] [--baseline BIN]
#
# --rounds R: runs per implementation and thread count (default 3).
# --updates N: timed updates per run, after 50 untimed warmup ones (default 1000).
# --threads LIST: thread counts, space-separated (default "1 2").
# --keep FILE: also write every run's JSON line there ("fast T {...}" / "fast-bf16 T {...}" /
#   "candle T {...}" / "torch T {...}" / "torch-bf16 T {...}").
# --torch-bf16 yes|no|auto: PyTorch's bf16 autocast rows (default auto: only
#   where the CPU has bf16 instructions, avx512_bf16 or amx_bf16; elsewhere
#   autocast emulates them and one run of 1000 updates took 236 s on an AMD
#   EPYC, 17x fp32, a row that measures nothing but the emulation).
# --baseline BIN: also run the fast engine of another learner binary (e.g.
#   one built from the commit before a change) in every round, interleaved
#   with this one's: rows "fast-base" (and "fast-bf16-base" where the CPU has
#   bf16 instructions), and this build's / the baseline's, as the ratio of the
#   medians and the median of the per-round ratios.
#
# Per round and thread count it runs `learner bench --algo sac --engine fast`,
# `... --engine candle` and torch_sac_update.py one process at a time, the
# order reversed every other round, so a burst of load from another process
# tends to hit all three. Rates are wall clock, as the programs measure them.
# The table shows, per implementation and thread count, the median updates/s
# and the min-max spread over the rounds, then each Rust engine / torch per
# thread count and engine-best / PyTorch-best (each side at its best thread
# count). On a shared machine trust the ratios of one run, not the absolute
# rates.
#
# PyTorch runs get OMP_WAIT_POLICY=PASSIVE unless the caller sets it: with
# libgomp's default spin-waiting, 2 threads on 2 cores that other processes
# also use ran 3-10x slower than 1 thread (a descheduled thread stalls each
# of the ~100 parallel regions of an update); PASSIVE made 2 threads about as
# fast as 1 there and did not slow 1 thread down.
#
# PyTorch comes from .venv-torch (git-ignored), made here on first use with
# torch==2.15.0 (and numpy) from PyPI. PyPI's Linux torch wheels are CUDA builds: they
# need the nvidia-* / cuda-* wheels just to import (libtorch_cpu links
# libcudart and libcupti), so the first install downloads about 2.9 GB (30
# wheels) and takes about 2 minutes; the venv is about 5.3 GB. No GPU is used.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

TORCH_VERSION=2.15.0
NUMPY_VERSION=2.4.6 # torch warns on import without numpy
rounds=3
updates=1000
threads="1 2"
keep=
baseline=
torch_bf16=auto
while [ $# -gt 0 ]; do
  case $1 in
    --rounds) rounds=${2:?--rounds needs a value}; shift 2 ;;
    --updates) updates=${2:?--updates needs a value}; shift 2 ;;
    --threads) threads=${2:?--threads needs a value}; shift 2 ;;
    --keep) keep=${2:?--keep needs a file}; shift 2 ;;
    --baseline) baseline=${2:?--baseline needs a learner binary}; shift 2 ;;
    --torch-bf16) torch_bf16=${2:?--torch-bf16 needs yes, no or auto}; shift 2 ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "bench-learner: unknown argument $1" >&2; exit 2 ;;
  esac
done
for v in "$rounds" "$updates"; do
  case $v in ''|*[!0-9]*|0) echo "bench-learner: --rounds and --updates must be positive integers" >&2; exit 2 ;; esac
done
for t in $threads; do
  case $t in *[!0-9]*|0) echo "bench-learner: --threads must list positive integers" >&2; exit 2 ;; esac
done
[ -n "${threads// /}" ] || { echo "bench-learner: --threads is empty" >&2; exit 2; }
case $torch_bf16 in
  yes|no) ;;
  auto) if grep -qwE 'avx512_bf16|amx_bf16' /proc/cpuinfo; then torch_bf16=yes; else torch_bf16=no; echo "bench-learner: no torch-bf16 rows: this CPU has no bf16 instructions (--torch-bf16 yes to run them anyway)" >&2; fi ;;
  *) echo "bench-learner: --torch-bf16 must be yes, no or auto" >&2; exit 2 ;;
esac
if [ -n "$baseline" ] && ! [ -x "$baseline" ]; then echo "bench-learner: --baseline $baseline is not an executable" >&2; exit 2; fi

# .venv-torch with torch==$TORCH_VERSION and numpy; idempotent, quiet on success.
venv="$root/.venv-torch"
py="$venv/bin/python"
have_torch() {
  "$py" -c "import importlib.metadata as m, sys
sys.exit((m.version('torch'), m.version('numpy')) != ('$TORCH_VERSION', '$NUMPY_VERSION'))" 2>/dev/null
}
if ! { [ -x "$py" ] && have_torch; }; then
  if [ ! -x "$py" ]; then
    base=${PYTHON:-$(command -v python3.11 || command -v python3)}
    if ! out=$("$base" -m venv "$venv" 2>&1); then
      echo "bench-learner: cannot create $venv with $base:" >&2
      echo "$out" >&2
      exit 1
    fi
  fi
  echo "bench-learner: installing torch==$TORCH_VERSION into $venv (CUDA wheels from PyPI: ~2.9 GB download, ~5.3 GB on disk, ~2 min)" >&2
  if ! out=$("$py" -m pip install --quiet --disable-pip-version-check --no-cache-dir \
      "torch==$TORCH_VERSION" "numpy==$NUMPY_VERSION" 2>&1); then
    echo "bench-learner: pip install torch==$TORCH_VERSION into $venv failed:" >&2
    echo "$out" >&2
    exit 1
  fi
  if ! have_torch || ! "$py" -c "import torch" 2>/dev/null; then
    echo "bench-learner: $venv still lacks an importable torch==$TORCH_VERSION with numpy==$NUMPY_VERSION" >&2
    exit 1
  fi
fi

scripts/setup.sh # libmujoco, which the learner binary links
cargo build --release --quiet -p maxent-learner
learner="$root/target/release/learner"

out=$(mktemp)
trap 'rm -f "$out"' EXIT
run_rust() { # engine threads [matmul [binary]]
  local line side=$1 bin=${4:-$learner}
  [ "${3:-f32}" = f32 ] || side="$1-bf16"
  [ "$bin" = "$learner" ] || side="$side-base"
  line=$(RUST_LOG=${RUST_LOG:-warn} "$bin" bench --algo sac --engine "$1" --updates "$updates" --threads "$2" --matmul "${3:-f32}" --json)
  echo "$side $2 $line" >>"$out"
}
run_torch() { # threads [--autocast-bf16]
  local line side=torch
  [ -z "${2:-}" ] || side=torch-bf16
  line=$(OMP_NUM_THREADS=$1 MKL_NUM_THREADS=$1 OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE} \
    "$py" tests/bench/torch_sac_update.py --updates "$updates" --threads "$1" ${2:-} --json)
  echo "$side $1 $line" >>"$out"
}
# The fast-bf16 rows on this CPU's bf16 hardware: AMX where the CPU and
# kernel run it, else AVX-512 BF16 (each forced mode is an error where it
# cannot run); none where the CPU has neither.
if amx_err=$("$learner" bench --algo sac --updates 1 --matmul amx --json 2>&1 >/dev/null); then
  bf16=amx
elif avx_err=$("$learner" bench --algo sac --updates 1 --matmul avx512-bf16 --json 2>&1 >/dev/null); then
  bf16=avx512-bf16
else
  bf16=
  echo "bench-learner: no fast-bf16 rows: ${amx_err##*Error: }; ${avx_err##*Error: }" >&2
fi
[ -z "$bf16" ] || echo "bench-learner: fast-bf16 rows are --matmul $bf16" >&2
rust_all() { # threads
  run_rust fast "$1"
  [ -z "$baseline" ] || run_rust fast "$1" f32 "$baseline"
  [ -z "$bf16" ] || run_rust fast "$1" "$bf16"
  [ -z "$baseline" ] || [ -z "$bf16" ] || run_rust fast "$1" "$bf16" "$baseline"
  run_rust candle "$1"
}
torch_all() { # threads
  run_torch "$1"
  [ "$torch_bf16" = no ] || run_torch "$1" --autocast-bf16
}
echo "bench-learner: $updates updates per run, $rounds rounds, threads $threads" >&2
for ((r = 1; r <= rounds; r++)); do
  for t in $threads; do
    if ((r % 2)); then
      rust_all "$t"; torch_all "$t"
    else
      torch_all "$t"; rust_all "$t"
    fi
  done
done
if [ -n "$keep" ]; then
  cp "$out" "$keep"
fi

"$py" - "$out" <<'PY'
import json, statistics as st, sys
runs = {}
for line in open(sys.argv[1]):
    side, t, js = line.split(" ", 2)
    runs.setdefault((side, int(t)), []).append(json.loads(js)["updates_per_s"])
threads = sorted({t for _, t in runs})
med = {k: st.median(v) for k, v in runs.items()}
print(f"{'impl':<7}{'threads':>8}{'median/s':>11}{'min-max/s':>15}{'runs':>6}")
sides = [s for s in ("fast", "fast-base", "fast-bf16", "fast-bf16-base", "candle", "torch", "torch-bf16") if any(k[0] == s for k in runs)]
engines = [s for s in sides if not s.startswith("torch")]
for side in sides:
    for t in threads:
        v = runs[(side, t)]
        print(f"{side:<11}{t:>8}{med[(side, t)]:>11.1f}{f'{min(v):.1f}-{max(v):.1f}':>15}{len(v):>6}")
for engine in engines:
    for t in threads:
        print(f"{engine}/torch at {t} thread{'s' if t > 1 else ''}: {med[(engine, t)] / med[('torch', t)]:.2f}x")
# This build against --baseline: the ratio of the medians, and the median of
# the per-round ratios (each round runs the two one after the other, so a
# burst of load hits both: the steadier of the two on a shared machine).
for mine, base in (("fast", "fast-base"), ("fast-bf16", "fast-bf16-base")):
    if base in sides:
        for t in threads:
            pairs = st.median(a / b for a, b in zip(runs[(mine, t)], runs[(base, t)]))
            print(f"{mine}/{base} (this build against --baseline) at {t} thread{'s' if t > 1 else ''}: "
                  f"{med[(mine, t)] / med[(base, t)]:.3f}x (per round: {pairs:.3f}x)")
best = {side: max(threads, key=lambda t: med[(side, t)]) for side in sides}
# PyTorch's best: fp32 or bf16 autocast, at its best thread count.
torch_best = max([s for s in ("torch", "torch-bf16") if s in sides], key=lambda s: med[(s, best[s])])
tb = best[torch_best]
for engine in engines:
    eb = best[engine]
    print(f"{engine}-best / PyTorch-best: {med[(engine, eb)]:.1f} ({eb}T) / {med[(torch_best, tb)]:.1f} ({torch_best} {tb}T)"
          f" = {med[(engine, eb)] / med[(torch_best, tb)]:.2f}x")
PY
