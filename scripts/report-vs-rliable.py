#!/usr/bin/env python3
"""scripts/report.py's aggregate against rliable's (a check, not a test: rliable is not a dependency).

For every setting of the committed protocol cells with 2+ seeds at a step,
and for synthetic score sets of 3, 5, 10 and 20 seeds: the interquartile
mean and the 95% percentile-bootstrap interval of report.py beside
rliable's (`get_interval_estimates` with `aggregate_iqm`, one task). The
IQMs must be equal; the intervals, drawn from different resamplings, within
the bootstrap's own noise (they are [min, max] for 3 seeds either way).

    python3 -m venv /tmp/rl && /tmp/rl/bin/pip install rliable==1.2.0 "pandas<3"
    /tmp/rl/bin/python scripts/report-vs-rliable.py docs/results/protocol
"""
import glob
import os
import random
import sys

import numpy as np
from rliable import library as rly
from rliable import metrics

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import report  # noqa: E402


def rliable_iqm(xs):
    pt, iv = rly.get_interval_estimates({"s": np.array(xs).reshape(-1, 1)}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=20000)
    return pt["s"][0], (iv["s"][0][0], iv["s"][1][0])


def compare(label, xs):
    mine_iqm, mine_ci = report.iqm(xs), report.ci(xs, random.Random(0))
    theirs_iqm, theirs_ci = rliable_iqm(xs)
    spread = max(xs) - min(xs)
    ok = abs(mine_iqm - theirs_iqm) <= 1e-9 * max(1.0, abs(theirs_iqm)) and all(abs(a - b) <= 0.05 * spread + 1e-9 for a, b in zip(mine_ci, theirs_ci))
    print(f"{'ok ' if ok else 'BAD'} {label:70s} n={len(xs):2d}  report.py {mine_iqm:9.1f} [{mine_ci[0]:9.1f}, {mine_ci[1]:9.1f}]  rliable {theirs_iqm:9.1f} [{theirs_ci[0]:9.1f}, {theirs_ci[1]:9.1f}]")
    return ok


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "docs/results/protocol"
    groups = {}
    for cell in sorted(glob.glob(os.path.join(root, "*", "*", ""))):
        grid, name = cell.rstrip("/").split("/")[-2:]
        if grid.startswith("peer-") or not os.path.exists(os.path.join(cell, "meta.json")):
            continue
        setting = ",".join(p for p in name.split(",") if not p.startswith("seed="))
        groups.setdefault(f"{grid} {setting}", []).append(report.load(cell))
    ok = True
    for label, runs in groups.items():
        for step in report.STEPS:
            xs = [s for s in (report.score(r, step) for r in runs) if s is not None]
            if len(xs) >= 2:
                ok &= compare(f"{label} @ {step // 1000}k", xs)
    rng = np.random.default_rng(24)
    for n in (3, 5, 10, 20):
        ok &= compare("synthetic, lognormal scores", list(rng.lognormal(7, 0.5, n)))
    print("report.py agrees with rliable" if ok else "report.py DISAGREES with rliable")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
