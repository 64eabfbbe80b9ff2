#!/usr/bin/env python3
"""Imports a peer run's episodes into docs/results/protocol/ as cells `learner plot` reads.

    python3 scripts/peer-import.py RUNS_DIR docs/results/protocol/peer-cleanrl

RUNS_DIR holds one folder per run, `<Env-vN>-seed<S>/episodes.csv` with the
columns `global_step,episodic_return,episodic_length` (one row per finished
training episode, as CleanRL's sac_continuous_action.py logs them with its
0-based step index). Each becomes `OUT/env=<Env>,algo=cleanrl-sac,seed=<S>/`
with a metrics.csv (`global_step` made 1-based, maxent's count of env
steps taken, the random warm-up included; `charts/episodic_return`,
`charts/episodic_length`), a meta.json naming the env with the run's
`run.json` (what ran, the CPU, the versions; peer-cleanrl.py writes it)
as JSON text under "run" and its wall-clock in seconds under "wall_s" (every
value a string, as in a checkpoint's meta.json, which `learner plot` reads) (from the folder's file times:
the script written at the start to `done`, or to the last episode of a run
that has not finished), and a `done` marker when the run's folder has one. Python 3 standard library only.
"""
import csv
import json
import os
import re
import sys


def main():
    src, out = sys.argv[1], sys.argv[2]
    for name in sorted(os.listdir(src)):
        m = re.fullmatch(r"(.+-v\d+)-seed(\d+)", name)
        path = os.path.join(src, name, "episodes.csv")
        if not m or not os.path.exists(path):
            continue
        env, seed = m.group(1), m.group(2)
        cell = os.path.join(out, f"env={env},algo=cleanrl-sac,seed={seed}")
        os.makedirs(cell, exist_ok=True)
        with open(path) as f:
            rows = [r for r in csv.DictReader(f) if r.get("episodic_length")]
        with open(os.path.join(cell, "metrics.csv"), "w") as f:
            f.write("global_step,charts/episodic_return,charts/episodic_length\n")
            for r in rows:
                f.write(f"{int(r['global_step']) + 1},{r['episodic_return']},{r['episodic_length']}\n")
        meta = {"env_id": env, "source": "CleanRL sac_continuous_action.py (see README.md here)"}
        run_json = os.path.join(src, name, "run.json")
        if os.path.exists(run_json):
            with open(run_json) as f:
                # meta.json is a map of strings (as a checkpoint's): the record as JSON text.
                meta["run"] = json.dumps(json.load(f), sort_keys=True)
        start = os.path.join(src, name, "sac_continuous_action.py")
        end = os.path.join(src, name, "done")
        if not os.path.exists(end):
            end = path
        if os.path.exists(start):
            meta["wall_s"] = f"{os.path.getmtime(end) - os.path.getmtime(start):.1f}"
        with open(os.path.join(cell, "meta.json"), "w") as f:
            json.dump(meta, f, indent=2)
            f.write("\n")
        if os.path.exists(os.path.join(src, name, "done")):
            open(os.path.join(cell, "done"), "w").close()
        print(f"{cell}: {len(rows)} episodes, last at {rows[-1]['global_step'] if rows else '-'}")


if __name__ == "__main__":
    main()
