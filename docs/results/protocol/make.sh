#!/usr/bin/env bash
# Redraws docs/results/protocol/ from the committed cells (scripts/protocol.sh
# sync copies them here as the runs grow): per grid, the deterministic
# evaluation curves with the published values (eval-<grid>.png), the
# training-return curves (the stochastic policy's episodes, averaged per 10k
# env steps, as seed 001 and CleanRL plot them; train-<grid>.png), and
# scores.md (scripts/report.py: IQM and 95% bootstrap CIs of the last 5
# evaluations at 100k, 300k, 1M).
#   docs/results/protocol/make.sh      # from the repository root, after a release build
set -euo pipefail
shopt -s nullglob
cd "$(dirname "$0")/../../.."
learner=${MAXENT_LEARNER:-target/release/learner}
d=docs/results/protocol
# Training-return references: only the sources that report training episodes.
train_refs=$(mktemp)
trap 'rm -f "$train_refs"' EXIT
{ grep -v '^#' "$d/published.csv" | head -1; grep 'training return' "$d/published.csv"; } > "$train_refs"
# A grid's cells that have their meta.json (a cell's first one comes with
# its first checkpoint; before it, its labels are unknown): drawn.
with_meta() { local c; for c in "$@"; do [ -f "$c/metrics.csv" ] && [ -f "$c/meta.json" ] && echo "$c"; done; return 0; }
for g in "$d"/*/; do
  name=$(basename "$g")
  mapfile -t m < <(with_meta "$g"*/); [ ${#m[@]} -gt 0 ] || continue
  [ "$name" = peer-cleanrl ] && continue # training episodes only: drawn below, beside maxent's
  "$learner" plot "${m[@]}" --every 10000 --reference "$d/published.csv" --out "$d/eval-$name.png" \
    --title "$name: deterministic evaluation (10 episodes every 10k env steps), mean and min-max over seeds" >/dev/null
  "$learner" plot "${m[@]}" --metric charts/episodic_return --bin 10000 --reference "$train_refs" --out "$d/train-$name.png" \
    --title "$name: training episodic return (stochastic policy), mean per 10k env steps, min-max over seeds" >/dev/null
done
# The peer run (CleanRL's SAC on PyTorch, this machine; peer-cleanrl/README.md)
# beside maxent's SAC v2 (the papers' settings, and on HalfCheetah also the
# critics at CleanRL's 1e-3), training return, on the env steps both have.
peer=("$d"/peer-cleanrl/*/metrics.csv)
if [ ${#peer[@]} -gt 0 ]; then
  peer_envs=$(ls -d "$d"/peer-cleanrl/*/ | sed -n 's/.*env=\([^,]*\),.*/\1/p' | sort -u)
  cells=()
  for e in $peer_envs; do
    # maxent's papers' settings: the HalfCheetah question's 3 seeds of them
    # where it ran them (its 300k cells), else the benchmark's own cells;
    # and the critics at CleanRL's 1e-3 where that grid ran it.
    mapfile -t own < <(with_meta "$d"/halfcheetah-gap/env="$e",algo=sac,seed=*/)
    [ ${#own[@]} -gt 0 ] || mapfile -t own < <(with_meta "$d"/benchmark-sac-v2/env="$e",*/)
    mapfile -t qlr < <(with_meta "$d"/halfcheetah-gap/env="$e",algo=sac,q-lr=0.001,seed=*/)
    cells+=("${own[@]}" "${qlr[@]}" "$d"/peer-cleanrl/env="$e",*)
  done
  "$learner" plot "${cells[@]}" --metric charts/episodic_return --bin 10000 --max-step 100000 --out "$d/train-vs-cleanrl.png" \
    --title "SAC v2: maxent (fast engine) against CleanRL (PyTorch), training episodic return per 10k env steps, same machine" >/dev/null
fi
# Issue 27's options (n-step 3, --normalize-obs) beside SAC v2's own Hopper
# cells (1-step, raw observations) read on the same first 300k env steps.
mapfile -t opts < <(with_meta "$d"/issue27-hopper-300k/*/)
if [ ${#opts[@]} -gt 0 ]; then
  "$learner" plot "$d"/benchmark-sac-v2/env=Hopper-v5,* "${opts[@]}" --every 10000 --max-step 300000 \
    --out "$d/eval-issue27-vs-sac-v2.png" \
    --title "Hopper-v5, SAC v2: n-step 3 and --normalize-obs against the defaults, deterministic evaluation, mean and min-max over seeds" >/dev/null
fi
python3 scripts/report.py "$d" > "$d/scores.md"
echo "docs/results/protocol: figures and scores.md redrawn"
