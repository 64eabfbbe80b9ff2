#!/usr/bin/env bash
# Redraws docs/results/ from the runs it holds (docs/results/runs/*: each
# cell's metrics.csv and meta.json, copied from
# `learner experiment experiments/seed001-short.toml --out runs/seed001-short`).
#   docs/results/make.sh            # from the repository root, after a release build
set -euo pipefail
cd "$(dirname "$0")/../.."
learner=target/release/learner
r=docs/results/runs
plot() { # name title... : learner plot over the given runs, a PNG and a markdown table
  local name=$1; shift
  "$learner" plot "$@" --out "docs/results/$name.png" --at 10000,20000,30000 --table "docs/results/$name.md" >/dev/null
}
plot sac-v1 "$r"/env=Hopper-v5,algo=sac-v1,alpha=0.2,seed=* "$r"/env=HalfCheetah-v5,* "$r"/env=Humanoid-v5,*
plot alpha-ablation "$r"/env=Hopper-v5,algo=sac-v1,alpha=0.05,* "$r"/env=Hopper-v5,algo=sac-v1,alpha=0.2,seed=* "$r"/env=Hopper-v5,algo=sac-v1,alpha=1,*
plot reinforce-vs-sac "$r"/env=Hopper-v5,algo=reinforce,* "$r"/env=Hopper-v5,algo=sac-v1,alpha=0.2,seed=*
plot replay "$r"/env=Hopper-v5,algo=sac-v1,alpha=0.2,seed=* "$r"/env=Hopper-v5,algo=sac-v1,alpha=0.2,replay=*
plot algorithms "$r"/env=Hopper-v5,algo=sac-v1,alpha=0.2,seed=* "$r"/env=Hopper-v5,algo=sac,* "$r"/env=Hopper-v5,algo=tac,*
# Issue 13: SAC v2 on Hopper-v5 with fp32 and with bf16 (AMX) matmuls, 3 seeds, 100k steps
# (`learner experiment experiments/hopper-bf16.toml`; the cells in docs/results/bf16-runs/).
b=docs/results/bf16-runs
"$learner" plot "$b"/env=Hopper-v5,algo=sac,matmul=f32,* "$b"/env=Hopper-v5,algo=sac,matmul=bf16,* \
  --out docs/results/bf16-vs-fp32.png --at 30000,60000,100000 --table docs/results/bf16-vs-fp32.md >/dev/null
python3 scripts/results.py "$r" > docs/results/table.md
echo "docs/results: 6 figures (+ their tables) and table.md redrawn"
