#!/usr/bin/env python3
"""The Python actor against the Rust actor (issue 28's benchmark, not a test).

For each env: a learner on loopback, then one actor at a time (Rust, then
Python, alternating --rounds times), each alone for --seconds after its
first batch; prints env steps/s and transitions inserted/s of each, and the
ratio Python / Rust. Two phases per actor:
- `random`: the learner's warm-up (uniform actions: env, codec and zenoh);
- `policy`: acting with the broadcast policy (`--updates-per-step 0.02`, so
  the learner's updates do not hold the actors back).
Then `--fed N,...`: N Python actors at once on a learner with its defaults
(one update per env step), the learner's updates/s: how many Python actors
a 2-core learner keeps fed.

    MAXENT_BIN_DIR=target/release .venv/bin/python scripts/bench-python-actor.py [--envs InvertedPendulum-v5,Hopper-v5] [--seconds 15] [--rounds 2] [--fed 1,2,4]
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

from benchlib import BIN, ROOT, cpu_model, free_port, read_json


def start(cmd, log, env=None):
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def stop(p):
    p.terminate()
    try:
        p.wait(10)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def learner(d, port, run, env_id, extra):
    out = os.path.join(d, f"out-{run}")
    cmd = [os.path.join(BIN, "learner"), "--listen", f"tcp/127.0.0.1:{port}", "--run", run, "--env", env_id, "--out", out, "--log-every", "0.5", "--hidden", "64,64"] + extra
    return start(cmd, open(os.path.join(d, f"learner-{run}.log"), "w")), out


def actor(d, kind, port, run, env_id, ident, envs):
    status = os.path.join(d, f"{ident}.json")
    if kind == "rust":
        cmd = [os.path.join(BIN, "actor"), "--connect", f"tcp/127.0.0.1:{port}", "--run", run, "--id", ident, "--envs", str(envs), "--status", status]
        env = None
    else:
        cmd = [sys.executable, "-m", "maxent_actor", "--connect", f"tcp/127.0.0.1:{port}", "--run", run, "--id", ident, "--env", env_id, "--envs", str(envs), "--status", status]
        env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    return start(cmd, open(os.path.join(d, f"{ident}.log"), "w"), env), status


def measure(d, kind, port, run, env_id, ident, envs, seconds, out, policy):
    p, status = actor(d, kind, port, run, env_id, ident, envs)
    try:
        t_end = time.time() + 120
        while time.time() < t_end:
            s, l = read_json(status), read_json(os.path.join(out, "status.json"))
            ready = s and s.get("batches_sent", 0) > 0 and (not policy or s.get("policy_version", 0) > 0)
            if ready and l:
                break
            time.sleep(0.2)
        else:
            raise SystemExit(f"{kind} actor never got going (see {d})")
        s0, l0, t0 = read_json(status), read_json(os.path.join(out, "status.json")), time.time()
        time.sleep(seconds)
        s1, l1, t1 = read_json(status), read_json(os.path.join(out, "status.json")), time.time()
        dt = t1 - t0
        steps = (s1["env_steps"] - s0["env_steps"]) / dt
        ins = (l1["inserted_by_actor"].get(ident, 0) - l0["inserted_by_actor"].get(ident, 0)) / dt
        return steps, ins
    finally:
        stop(p)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", default="InvertedPendulum-v5,Hopper-v5")
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--actor-envs", type=int, default=1, help="envs per actor")
    ap.add_argument("--fed", default="1,2,4", help="Python actors at once for the 'kept fed' measurement ('' to skip)")
    a = ap.parse_args()
    cpu = cpu_model()
    print(f"CPU: {cpu}, {os.cpu_count()} cores; binaries {BIN}; {a.seconds:.0f} s a measurement, {a.actor_envs} env(s) per actor")
    d = tempfile.mkdtemp(prefix="maxent-bench-py-")
    for env_id in a.envs.split(","):
        for phase, extra in [("random", ["--start-steps", "100000000"]), ("policy", ["--start-steps", "2000", "--updates-per-step", "0.02", "--weight-sync-period", "20"])]:
            port = free_port()
            run = f"{env_id.split('-')[0].lower()}-{phase}"
            lp, out = learner(d, port, run, env_id, extra)
            try:
                rows = {"rust": [], "python": []}
                for r in range(a.rounds):
                    for kind in ("rust", "python"):
                        rows[kind].append(measure(d, kind, port, run, env_id, f"{run}-{kind}-{r}", a.actor_envs, a.seconds, out, phase == "policy"))
                for kind, v in rows.items():
                    print(f"{env_id:22} {phase:7} {kind:7} env steps/s " + " ".join(f"{s:8.0f}" for s, _ in v) + "   inserted/s " + " ".join(f"{i:8.0f}" for _, i in v))
                ratio = [p[0] / r[0] for p, r in zip(rows["python"], rows["rust"])]
                print(f"{env_id:22} {phase:7} python/rust env steps/s: " + " ".join(f"{x:.2f}x" for x in ratio))
            finally:
                stop(lp)
    if a.fed:
        env_id = a.envs.split(",")[0]
        for n in [int(x) for x in a.fed.split(",")]:
            port = free_port()
            run = f"fed-{n}"
            lp, out = learner(d, port, run, env_id, ["--start-steps", "1000"])
            ps = [actor(d, "python", port, run, env_id, f"fed{n}-{k}", a.actor_envs)[0] for k in range(n)]
            try:
                t_end = time.time() + 120
                while time.time() < t_end and ((read_json(os.path.join(out, "status.json")) or {}).get("updates", 0) < 500):
                    time.sleep(0.5)
                l0, t0 = read_json(os.path.join(out, "status.json")), time.time()
                time.sleep(a.seconds)
                l1, t1 = read_json(os.path.join(out, "status.json")), time.time()
                ups = (l1["updates"] - l0["updates"]) / (t1 - t0)
                ins = (l1["inserted"] - l0["inserted"]) / (t1 - t0)
                print(f"{env_id:22} {n} Python actors: learner updates/s {ups:7.0f}, inserted/s {ins:7.0f} (hidden 64,64, one update per env step)")
            finally:
                for p in ps:
                    stop(p)
                stop(lp)


if __name__ == "__main__":
    main()
