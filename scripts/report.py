#!/usr/bin/env python3
"""The tables of docs/results/protocol/: issue 24's long runs, scored as the field's best report.

    python3 scripts/report.py docs/results/protocol > docs/results/protocol/scores.md

Reads every cell under the argument (a grid's output as `scripts/protocol.sh
sync` copies it: `<grid>/<env=E,algo=A,...,seed=S>/metrics.csv`, `meta.json`,
`timing.csv`, `provenance.jsonl`) and prints, per grid and setting:

- the score at 100k, 300k and 1M env steps (the x axis counts the random
  warm-up): for each seed the mean of its last 5 deterministic evaluations up
  to that step (every 10k env steps, 10 episodes each), then over seeds the
  interquartile mean (IQM) with a 95% bootstrap confidence interval
  (rliable's method, Agarwal et al. 2021: resample the seeds with replacement
  2000 times, percentile interval; one task, so the stratified bootstrap is
  the plain one; the RNG is seeded, so the table is the same every time;
  scripts/report-vs-rliable.py checks both against rliable itself),
  and the per-seed scores;
- the training return at 100k: the mean return of the stochastic policy's
  episodes that ended in the last 10k env steps before it (what CleanRL logs;
  the peer run has only this);
- published values at 100k, 300k and 1M env steps (docs/results/protocol/published.csv;
  Tianshou's at its 100k, 300k and 1M updates, 10k env steps later here);
- how far each cell has run, its wall-clock (timing.csv, meta.json), the
  CPUs and matmul modes it ran on (provenance.jsonl).

Python 3 standard library only.
"""
import csv
import json
import os
import random
import sys

STEPS = [100_000, 300_000, 1_000_000]
EVAL_EVERY = 10_000
LAST = 5
BOOTSTRAP = 2000


def iqm(xs):
    """Interquartile mean as rliable (scipy.stats.trim_mean(x, 0.25)): int(n/4) cut off each end."""
    xs = sorted(xs)
    k = int(len(xs) * 0.25)
    kept = xs[k:len(xs) - k] if len(xs) > 2 * k else xs
    return sum(kept) / len(kept)


def ci(xs, rng):
    """95% percentile bootstrap interval of the IQM over seeds."""
    if len(xs) < 2:
        return (float("nan"), float("nan"))
    stats = sorted(iqm([rng.choice(xs) for _ in xs]) for _ in range(BOOTSTRAP))
    return (stats[int(0.025 * BOOTSTRAP)], stats[int(0.975 * BOOTSTRAP) - 1])


def read_csv(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def load(cell):
    rows = read_csv(os.path.join(cell, "metrics.csv"))
    evals, episodes = {}, []
    for r in rows:
        if r.get("charts/episodic_return"):
            episodes.append((int(r["global_step"]), float(r["charts/episodic_return"])))
        v = r.get("charts/eval_return")
        s = int(r["global_step"])
        # Only the evaluation grid (older learners evaluated once more when stopped).
        if v and s % EVAL_EVERY == 0:
            evals[s] = float(v)
    with open(os.path.join(cell, "meta.json")) as f:
        meta = json.load(f)
    # Timing: in metrics.csv before provenance (issue 24), in timing.csv after.
    timing = read_csv(os.path.join(cell, "timing.csv")) or rows
    # time/wall_s is cumulative; rows without it (older learners) carry SPS,
    # the mean since their segment started: a segment of such rows took
    # (last step - first step before it) / its last SPS.
    wall, last_wall, seg_start, seg_end = 0.0, 0.0, 0, None
    for r in timing:
        s = int(r["global_step"])
        if r.get("time/wall_s"):
            last_wall = float(r["time/wall_s"])
            if seg_end:
                wall += seg_end
                seg_end = None
            seg_start = s
        elif r.get("charts/SPS") and float(r["charts/SPS"]) > 0:
            seg_end = (s - seg_start) / float(r["charts/SPS"])
    wall += last_wall + (seg_end or 0.0)
    cpus, modes = set(), set()
    prov = os.path.join(cell, "provenance.jsonl")
    if os.path.exists(prov):
        with open(prov) as f:
            for line in f:
                p = json.loads(line)
                cpu = p["cpu"]
                # The model name and, where recorded (from 2026-12-25), the family and model numbers.
                ident = cpu.get("id", "unknown")
                cpus.add(cpu["model"] + (" (" + ident.split(" ", 1)[-1] + ")" if ident != "unknown" else ""))
                modes.add(p["resolved"]["matmul"])
    # An imported peer run (scripts/peer-import.py): its wall-clock and CPU in meta.json.
    if not wall and meta.get("wall_s"):
        wall = float(meta["wall_s"])
    peer = json.loads(meta["run"]) if isinstance(meta.get("run"), str) else {}
    if not cpus and peer.get("cpu"):
        cpus.add(peer["cpu"])
        modes.add("f32 (PyTorch " + peer.get("versions", {}).get("torch", "?") + ")")
    reached = max([int(r["global_step"]) for r in rows] or [0])
    return {"env": meta.get("env_id", "?"), "evals": evals, "episodes": episodes, "reached": reached, "wall_s": wall,
            "done": os.path.exists(os.path.join(cell, "done")), "cpus": cpus, "modes": modes}


def score(run, step):
    """Mean of the last LAST evaluations up to `step`, or None if the run has not got there."""
    pts = [run["evals"][s] for s in range(step - (LAST - 1) * EVAL_EVERY, step + 1, EVAL_EVERY) if s in run["evals"]]
    return sum(pts) / len(pts) if len(pts) == LAST else None


TRAIN_AT = 100_000


def train_return(run, step=TRAIN_AT, window=10_000):
    """Mean training return of the episodes that ended in (step - window, step], or None."""
    xs = [g for s, g in run["episodes"] if step - window < s <= step]
    return sum(xs) / len(xs) if xs else None


def published(root):
    """{env: {step: ["value source", ...]}} for each of STEPS: the published
    values drawn within 10k env steps of it (Tianshou's, shifted by its 10k
    random steps, stand at 110k, 310k and 1.01M)."""
    out = {}
    path = os.path.join(root, "published.csv")
    if not os.path.exists(path):
        return out
    with open(path) as f:
        lines = [l for l in f if l.strip() and not l.startswith("#")]
    for r in csv.DictReader(lines):
        for s in STEPS:
            if abs(int(r["step"]) - s) <= 10_000:
                out.setdefault(r["env"], {}).setdefault(s, []).append(f"{float(r['value']):.0f} {r['label'].split(' (')[0]}")
    return out


def hms(s):
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min" if s >= 3600 else f"{s / 60:.0f} min"


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "docs/results/protocol"
    pub = published(root)
    rng = random.Random(0)
    print("<!-- made by scripts/report.py from the committed cells; do not edit -->")
    for grid in sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d))):
        groups = {}
        for c in sorted(os.listdir(os.path.join(root, grid))):
            cell = os.path.join(root, grid, c)
            if os.path.exists(os.path.join(cell, "metrics.csv")) and os.path.exists(os.path.join(cell, "meta.json")):
                setting = ",".join(p for p in c.split(",") if not p.startswith("seed="))
                groups.setdefault(setting, []).append(load(cell))
        if not groups:
            continue
        print(f"\n### {grid}\n")
        head = ["setting", "seeds (done)", "env steps reached"]
        head += [f"score @ {s // 1000}k: IQM [95% CI] (seeds)" for s in STEPS]
        head += ["training return @ 100k: mean (seeds)"] + [f"published @ {s // 1000}k" for s in STEPS] + ["wall-clock / cell", "CPU, matmul"]
        print("| " + " | ".join(head) + " |")
        print("|" + "---|" * len(head))
        for setting, runs in groups.items():
            cells = [setting.replace(",", ", "), f"{len(runs)} ({sum(r['done'] for r in runs)})",
                     ", ".join(f"{r['reached'] // 1000}k" for r in runs)]
            for s in STEPS:
                xs = [score(r, s) for r in runs]
                have = [x for x in xs if x is not None]
                if not have:
                    cells.append("-")
                    continue
                lo, hi = ci(have, rng)
                per = ", ".join("-" if x is None else f"{x:.0f}" for x in xs)
                band = f" [{lo:.0f}, {hi:.0f}]" if len(have) > 1 else ""
                cells.append(f"**{iqm(have):.0f}**{band} ({per})" + ("" if len(have) == len(runs) else f" {len(have)} of {len(runs)} seeds"))
            tr = [train_return(r) for r in runs]
            have = [x for x in tr if x is not None]
            cells.append(f"{sum(have) / len(have):.0f} (" + ", ".join("-" if x is None else f"{x:.0f}" for x in tr) + ")" if have else "-")
            cells += ["; ".join(pub.get(runs[0]["env"], {}).get(s, [])) or "-" for s in STEPS]
            walls = [r["wall_s"] for r in runs if r["wall_s"] > 0]
            cells.append(hms(sum(walls) / len(walls)) + (" (so far)" if not all(r["done"] for r in runs) else "") if walls else "-")
            cpus = sorted(set().union(*(r["cpus"] for r in runs)))
            modes = sorted(set().union(*(r["modes"] for r in runs)))
            cells.append((", ".join(cpus) or "?") + "; " + (", ".join(modes) or "?"))
            print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
