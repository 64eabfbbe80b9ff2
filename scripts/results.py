#!/usr/bin/env python3
"""The table of docs/results/: maxent's seed-001 runs beside published values.

    python3 scripts/results.py docs/results/runs > docs/results/table.md

Reads every run directory under the argument (`metrics.csv` and
`meta.json`, as `learner train` writes them; a grid's cells are named
`env=E,algo=A,...,seed=S`), groups the seeds of each setting, and prints a
markdown table: the deterministic evaluation return (mean, min, max over
seeds) at each step count, the wall-clock of one run (env steps / SPS) and
its updates/s, with published returns at the same step counts where they
exist. Python 3 standard library only.
"""
import csv
import json
import os
import sys

STEPS = [10000, 20000, 30000]

# Published SAC returns at early step counts. Tianshou's MuJoCo benchmark
# (thu-ml/tianshou, examples/mujoco/benchmark/<Env>-v3/sac/test_rew_10seeds.csv):
# v3 tasks, 10 seeds, mean +- std, 10k random steps first, batch 256.
# REINFORCE: the same benchmark's reinforce/ (no critic; first point 92k).
PUBLISHED = {
    ("Hopper-v5", "sac"): {20000: "350.8 ± 59.4", 30000: "493.4 ± 206.0"},
    ("HalfCheetah-v5", "sac"): {20000: "2641.1 ± 503.3", 30000: "3525.4 ± 501.1"},
    ("Humanoid-v5", "sac"): {20000: "449.6 ± 50.5", 30000: "527.9 ± 62.4"},
}
PUBLISHED_SOURCE = (
    "Tianshou SAC (v3 tasks, 10 seeds, mean ± std; "
    "thu-ml/tianshou examples/mujoco/benchmark/*/sac/test_rew_10seeds.csv)"
)


def runs(root):
    for dirpath, _, files in os.walk(root):
        if "metrics.csv" in files and "meta.json" in files:
            yield dirpath


def setting_of(name):
    parts = [p for p in name.split(",") if not p.startswith("seed=")]
    return ",".join(parts)


def load(run):
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    with open(os.path.join(run, "meta.json")) as f:
        meta = json.load(f)
    evals = {}
    for r in rows:
        if r.get("charts/eval_return"):
            evals[int(r["global_step"])] = float(r["charts/eval_return"])
    # Timing sits in metrics.csv in runs before provenance (issue 24), in timing.csv after.
    timing = rows
    if os.path.exists(os.path.join(run, "timing.csv")):
        with open(os.path.join(run, "timing.csv")) as f:
            timing = list(csv.DictReader(f))
    last = timing[-1]
    steps = int(last["global_step"])
    sps = float(last["charts/SPS"])
    ups = float(last["charts/updates_per_s"])
    return {"env": meta["env_id"], "evals": evals, "steps": steps, "wall_s": steps / sps if sps > 0 else float("nan"), "ups": ups}


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "docs/results/runs"
    groups = {}
    for run in sorted(runs(root)):
        groups.setdefault(setting_of(os.path.basename(run)), []).append(load(run))
    head = ["setting", "seeds"] + [f"eval @ {s // 1000}k (mean [min, max])" for s in STEPS]
    # Tianshou's env_step leaves out its 10k random steps: its 20k is 30k env steps here.
    head += ["Tianshou @ its 20k (30k env steps, 20k updates)", "Tianshou @ its 30k (40k env steps)", "wall-clock / run", "updates/s"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for setting, rs in sorted(groups.items()):
        cells = [setting.replace(",", ", "), str(len(rs))]
        for s in STEPS:
            v = [r["evals"][s] for r in rs if s in r["evals"]]
            cells.append(f"{sum(v) / len(v):.0f} [{min(v):.0f}, {max(v):.0f}]" if len(v) == len(rs) else "-")
        env = rs[0]["env"]
        algo = setting.split("algo=")[1].split(",")[0] if "algo=" in setting else ""
        family = "sac" if algo in ("sac", "sac-v1") and "replay=" not in setting else algo
        pub = PUBLISHED.get((env, family), {})
        cells += [pub.get(20000, "-"), pub.get(30000, "-")]
        wall = sum(r["wall_s"] for r in rs) / len(rs)
        cells.append(f"{wall / 60:.1f} min")
        cells.append(f"{sum(r['ups'] for r in rs) / len(rs):.0f}")
        print("| " + " | ".join(cells) + " |")
    print()
    print(f"Published: {PUBLISHED_SOURCE}. Near 1M steps (SAC v1 paper read off its graphs; CleanRL): "
          "Hopper ~3370 (SAC v1 paper), 2310 ± 343 (CleanRL); HalfCheetah ~10400, 9635 ± 1424; "
          "Humanoid ~5200, 4996 ± 686.")


if __name__ == "__main__":
    main()
