#!/usr/bin/env python3
"""End-to-end learner speed (a benchmark, not a test): the distributed run of
scripts/main.sh (Hopper-v5, SAC v2, 2 actors + 1 evaluator on loopback, the
default rate limiter of one update per inserted transition) for a fixed
number of updates, per learner configuration, alternated over rounds in one
run so that the configurations see the same machine.

Per run: updates/s end to end (from the learner's status.json, from the
first update after warm-up to --updates), env steps/s, and the projected
wall-clock time of 1M env steps at that rate (1M updates at one update per
step, plus the warm-up). Before the runs, `learner bench` with each
configuration's matmul and thread flags gives the update rate with no
actors, for the share the actors and the network cost.

Run by scripts/bench-e2e.sh (which builds first):
  scripts/bench-e2e.sh [--updates 20000] [--rounds 1]
                       [--config NAME=FLAGS ...] [--json FILE]

--config NAME=FLAGS: learner flags of one configuration (repeatable), e.g.
  --config "fp32=--threads 1" --config "amx2=--matmul amx --threads 2",
  or what determinism costs: --config "free=--threads 1"
  --config "lockstep=--threads 1 --lockstep a1,a2" (the actors are a1, a2).
  Default: fp32 1 thread, fp32 2 threads, and bf16 (AMX) at 1 and 2
  threads where `learner bench --matmul amx` runs on this machine.
"""
import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The binaries: the release build (bench-e2e.sh makes it), or MAXENT_BIN_DIR's.
BIN = os.environ.get("MAXENT_BIN_DIR") or os.path.join(ROOT, "target", "release")


def _helpers():
    """free_port / read_json / kill_all from bench-scaling.py (one definition)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_scaling", os.path.join(ROOT, "scripts", "bench-scaling.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


H = _helpers()
START_STEPS = 5000


def bench(flags):
    out = subprocess.run([os.path.join(BIN, "learner"), "bench", "--updates", "1000", "--json", *flags],
                         check=True, capture_output=True, text=True, env=dict(os.environ, RUST_LOG="warn")).stdout
    return json.loads(out.strip().splitlines()[-1])["updates_per_s"]


def one(name, flags, updates):
    d = tempfile.mkdtemp(prefix=f"maxent-e2e-{name}-")
    port = H.free_port()
    env = dict(os.environ, RUST_LOG="warn")
    procs = []
    ok = False
    try:
        lp = subprocess.Popen(
            [os.path.join(BIN, "learner"), "--listen", f"tcp/127.0.0.1:{port}", "--run", "e2e", "--env", "Hopper-v5",
             "--start-steps", str(START_STEPS), "--checkpoint-every", "0", "--out", d, "--log-every", "1",
             "--max-updates", str(updates), *flags],
            stdout=open(os.path.join(d, "learner.log"), "w"), stderr=subprocess.STDOUT, env=env)
        procs.append(lp)
        for i in ("a1", "a2", "eval"):
            extra = ["--eval"] if i == "eval" else []
            procs.append(subprocess.Popen(
                [os.path.join(BIN, "actor"), "--connect", f"tcp/127.0.0.1:{port}", "--run", "e2e", "--id", i, *extra],
                stdout=open(os.path.join(d, f"{i}.log"), "w"), stderr=subprocess.STDOUT, env=env))
        t_start = time.time()
        first = None  # (time, updates, inserted) at the first status past warm-up
        last = None
        while lp.poll() is None:
            s = H.read_json(os.path.join(d, "status.json"))
            if s and s["updates"] > 0:
                now = time.time()
                if first is None:
                    first = (now, s["updates"], s["inserted"])
                last = (now, s["updates"], s["inserted"], s.get("eval_return"))
            for p in procs[1:]:
                if p.poll() is not None:
                    raise SystemExit(f"{name}: an actor exited (status {p.returncode}); logs in {d}")
            if time.time() - t_start > 7200:
                raise SystemExit(f"{name}: not done after 2 h; logs in {d}")
            time.sleep(0.5)
        if lp.returncode != 0:
            raise SystemExit(f"{name}: the learner exited with {lp.returncode}; logs in {d}")
        s = H.read_json(os.path.join(d, "status.json"))
        end = time.time()
        t0, u0, i0 = first
        dt = max(end - t0, 1e-9)
        ups = (s["updates"] - u0) / dt
        warm = t0 - t_start
        ok = True
        return {
            "config": name, "flags": " ".join(flags), "updates": s["updates"],
            "warmup_s": round(warm, 1), "seconds": round(dt, 1),
            "updates_per_s": ups, "env_steps_per_s": (s["inserted"] - i0) / dt,
            "projected_1m_h": (warm + 1_000_000 / ups) / 3600.0,
            "eval_return": s.get("last_eval_return"),
        }
    finally:
        H.kill_all(procs)
        if ok:
            subprocess.run(["rm", "-rf", d])
        else:
            print(f"{name}: logs kept in {d}", file=sys.stderr)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--updates", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--config", action="append", default=[], metavar="NAME=FLAGS")
    ap.add_argument("--json", help="also write the rows to this file")
    a = ap.parse_args()
    if a.updates <= 0 or a.rounds <= 0:
        ap.error("--updates and --rounds must be positive")
    configs = []
    for c in a.config:
        name, sep, flags = c.partition("=")
        if not sep or not name:
            ap.error(f"--config {c!r}: expected NAME=FLAGS")
        configs.append((name, shlex.split(flags)))
    if not configs:
        configs = [("fp32-1T", ["--threads", "1"]), ("fp32-2T", ["--threads", "2"])]
        amx = subprocess.run([os.path.join(BIN, "learner"), "bench", "--updates", "1", "--matmul", "amx"],
                             capture_output=True, text=True)
        if amx.returncode == 0:
            configs += [("amx-1T", ["--matmul", "amx", "--threads", "1"]), ("amx-2T", ["--matmul", "amx", "--threads", "2"])]
        else:
            print(f"no AMX rows: {amx.stderr.strip().splitlines()[-1] if amx.stderr.strip() else amx.returncode}", flush=True)
    bench_flags = lambda flags: [f for i, f in enumerate(flags) if f in ("--threads", "--matmul") or (i > 0 and flags[i - 1] in ("--threads", "--matmul"))]
    benches = {name: bench(bench_flags(flags)) for name, flags in configs}
    for name, b in benches.items():
        print(f"learner bench {name}: {b:.1f} updates/s", flush=True)
    rows = []
    print(f"{'config':<10} {'updates/s':>9} {'of bench':>8} {'env steps/s':>11} {'warm-up':>8} {'1M steps':>9} {'eval':>7}", flush=True)
    for r in range(a.rounds):
        order = configs if r % 2 == 0 else list(reversed(configs))
        for name, flags in order:
            row = one(name, flags, a.updates)
            row["bench_updates_per_s"] = benches[name]
            rows.append(row)
            ev = row["eval_return"]
            print(f"{name:<10} {row['updates_per_s']:>9.1f} {row['updates_per_s'] / benches[name]:>8.0%} {row['env_steps_per_s']:>11.1f} "
                  f"{row['warmup_s']:>7.0f}s {row['projected_1m_h']:>8.2f}h {'-' if ev is None else str(round(ev)):>7}", flush=True)
    print(f"1M steps = warm-up + 1M updates at the measured rate; {a.updates} updates per run, Hopper-v5, 2 actors + evaluator")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"bench": benches, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
