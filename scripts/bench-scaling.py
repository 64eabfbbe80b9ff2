#!/usr/bin/env python3
"""Scaling of the distributed learner on this machine (a benchmark, not a test).

For each actor count N: a learner (Hopper-v5, SAC v2, the default rate
limiter: one update per inserted transition) and N actor processes of one
env each on loopback; after warm-up (learning started, 500 updates, all N
actors alive, and the rate limiter no longer pausing them), SECONDS of:

- env steps/s (inserted transitions/s: the rate limiter holds it at the
  update rate) and learner updates/s, also as a share of `learner bench`
  (the single-process update rate, measured just before and just after
  each row: the share is of their mean);
- the weight broadcast, publication -> applied in each actor (every
  actor's latencies of the weights applied in the window), p50 and p99,
  and publication -> received (decoded by the actor's subscriber, before
  its env loop applies it): the transport's share;
- policy lag (versions, the learner's mean over inserted batches);
- resident memory: the learner's, and the actors' mean and max (VmRSS);
- CPU over the window, in cores: the learner's `train` thread, its other
  threads (zenoh, ingest, broadcast), and all actors together;
- wake-ups per actor process per second (its threads' voluntary context
  switches): what idle actors cost the host's scheduler.

Run by scripts/bench-scaling.sh (which builds first):
  scripts/bench-scaling.sh [--seconds 60] [--actors "1 2 4 8 16 32 64"] [--actor-mode client|peer]
                           [--matmul f32|bf16|amx] [--json FILE]
"""
import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time

from benchlib import BIN, free_port, read_json


def rss_mib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


CLK = os.sysconf("SC_CLK_TCK")


def tasks(pid):
    """(name, /proc path) of each thread of a process (none once it is gone)."""
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return
    for t in tids:
        path = f"/proc/{pid}/task/{t}"
        try:
            with open(f"{path}/comm") as f:
                name = f.read().strip()
        except OSError:
            continue
        yield name, path


def cpu_s(pid, thread=lambda name: True):
    """CPU seconds (user + system) of the threads of a process whose name
    `thread` accepts (all of them by default)."""
    total = 0.0
    for name, path in tasks(pid):
        if not thread(name):
            continue
        try:
            with open(f"{path}/stat") as f:
                rest = f.read().rsplit(")", 1)[1].split()
            total += (int(rest[11]) + int(rest[12])) / CLK
        except (OSError, IndexError, ValueError):
            pass
    return total


def wakeups(pid):
    """Voluntary context switches of all of a process's threads so far (each
    is a thread going to sleep, so one wake-up to come)."""
    total = 0
    for _, path in tasks(pid):
        try:
            with open(f"{path}/status") as f:
                for line in f:
                    if line.startswith("voluntary_ctxt_switches:"):
                        total += int(line.split()[1])
        except (OSError, ValueError):
            pass
    return total


def cpu_sample(lp, actors):
    """(learner's train thread, the learner's other threads, all actors), CPU seconds."""
    return (cpu_s(lp.pid, lambda n: n == "train"), cpu_s(lp.pid, lambda n: n != "train"), sum(cpu_s(p.pid) for p in actors))


def kill_all(procs):
    """SIGKILL, then reap, every process."""
    for p in procs:
        try:
            p.send_signal(signal.SIGKILL)
        except OSError:
            pass
    for p in procs:
        p.wait()


def bench_updates(matmul="f32"):
    out = subprocess.run([os.path.join(BIN, "learner"), "bench", "--updates", "1000", "--json", "--matmul", matmul],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["updates_per_s"]


def pct(xs, q):
    if not xs:
        return float("nan")
    xs = sorted(xs)
    k = min(len(xs) - 1, max(0, int(round(q / 100.0 * (len(xs) - 1)))))
    return xs[k]


def one(n, seconds, mode, matmul="f32", learner_args=()):
    d = tempfile.mkdtemp(prefix=f"maxent-scale-{n}-")
    port = free_port()
    env = dict(os.environ, RUST_LOG="warn")
    procs = []
    lp = subprocess.Popen(
        [os.path.join(BIN, "learner"), "--listen", f"tcp/127.0.0.1:{port}", "--run", "scale", "--env", "Hopper-v5",
         "--start-steps", "5000", "--checkpoint-every", "0", "--out", d, "--log-every", "1", "--matmul", matmul, *learner_args],
        stdout=open(os.path.join(d, "learner.log"), "w"), stderr=subprocess.STDOUT, env=env)
    procs.append(lp)
    actors = []
    for i in range(1, n + 1):
        p = subprocess.Popen(
            [os.path.join(BIN, "actor"), "--connect", f"tcp/127.0.0.1:{port}", "--run", "scale", "--id", f"a{i}",
             "--mode", mode, "--status", os.path.join(d, f"a{i}.json")],
            stdout=open(os.path.join(d, f"a{i}.log"), "w"), stderr=subprocess.STDOUT, env=env)
        actors.append(p)
        procs.append(p)
    try:
        t0 = time.time()
        while True:
            s = read_json(os.path.join(d, "status.json"))
            # Steady state: learning, every actor alive, and the rate limiter
            # no longer pausing the actors. (Many actors overshoot the warm-up's
            # transitions before the first update; until the learner has caught
            # up with them, nobody inserts and the window would measure that.)
            if s and s["updates"] >= 500 and len(s["actors_alive"]) >= n and not s.get("paused", False):
                break
            if time.time() - t0 > 900:
                raise SystemExit(f"{n} actors: no warm-up after 900 s (status: {s})")
            for p in procs:
                if p.poll() is not None:
                    raise SystemExit(f"{n} actors: a process exited ({p.args[0]}, status {p.returncode}); logs in {d}")
            time.sleep(0.5)
        warm = time.time() - t0
        s0 = read_json(os.path.join(d, "status.json"))
        def counts(i):
            a = read_json(os.path.join(d, f"a{i}.json")) or {}
            return a.get("weights_applied", 0), a.get("weights_received", 0)
        a0 = {i: counts(i) for i in range(1, n + 1)}
        c0 = cpu_sample(lp, actors)
        w0 = sum(wakeups(p.pid) for p in actors)
        time.sleep(seconds)
        s1 = read_json(os.path.join(d, "status.json"))
        c1 = cpu_sample(lp, actors)
        w1 = sum(wakeups(p.pid) for p in actors)
        lat, recv = [], []
        applied = 0
        for i in range(1, n + 1):
            a = read_json(os.path.join(d, f"a{i}.json")) or {}
            k = a.get("weights_applied", 0) - a0[i][0]
            applied += k
            if k > 0:
                lat.extend(a.get("recent_apply_latency_us", [])[-k:])
            k = a.get("weights_received", 0) - a0[i][1]
            if k > 0:
                recv.extend(a.get("recent_receive_latency_us", [])[-k:])
        learner_rss = rss_mib(lp.pid)
        actor_rss = [rss_mib(p.pid) for p in actors]
        dt = seconds
        ups = (s1["updates"] - s0["updates"]) / dt
        row = {
            "actors": n,
            "mode": mode,
            "warmup_s": round(warm, 1),
            "env_steps_per_s": (s1["inserted"] - s0["inserted"]) / dt,
            "updates_per_s": ups,
            "broadcast_p50_ms": pct(lat, 50) / 1000.0,
            "broadcast_p99_ms": pct(lat, 99) / 1000.0,
            "broadcasts_applied": applied,
            # Publication -> received (decoded by the actor's subscriber): the transport's share.
            "receive_p50_ms": pct(recv, 50) / 1000.0,
            "receive_p99_ms": pct(recv, 99) / 1000.0,
            "policy_lag": s1["mean_policy_lag"],
            "learner_rss_mib": learner_rss,
            "actor_rss_mean_mib": statistics.mean(actor_rss),
            "actor_rss_max_mib": max(actor_rss),
            # CPU use over the window, in cores (1.0 = one core busy).
            "cpu_learner_train": (c1[0] - c0[0]) / dt,
            "cpu_learner_other": (c1[1] - c0[1]) / dt,
            "cpu_actors": (c1[2] - c0[2]) / dt,
            # Wake-ups of each actor process (all its threads), per second.
            "actor_wakeups_per_s": (w1 - w0) / dt / n,
            "lost_batches": s1["lost_batches"],
            "rejected": s1["rejected"],
        }
        return row
    finally:
        kill_all(procs)
        subprocess.run(["rm", "-rf", d])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60)
    ap.add_argument("--actors", default="1 2 4 8 16 32 64")
    ap.add_argument("--actor-mode", default="client", choices=["client", "peer"])
    ap.add_argument("--matmul", default="f32", choices=["f32", "bf16", "amx"], help="the learner's (and the bench's) --matmul")
    ap.add_argument("--json", help="also write the rows to this file")
    ap.add_argument("--learner-args", default="", help='more flags for the learner run (not the bench), e.g. "--broadcast-dtype f16"')
    a = ap.parse_args()
    counts = [int(x) for x in a.actors.split()]
    # `learner bench` before and after every row: each row's share is of the
    # mean of the two benches around it (this kind of host drifts by tens of
    # percent within a sweep).
    b0 = bench_updates(a.matmul)
    print(f"learner bench before: {b0:.1f} updates/s", flush=True)
    benches = [b0]
    rows = []
    hdr = f"{'actors':>6} {'env steps/s':>11} {'updates/s':>9} {'of bench':>8} {'bcast p50':>9} {'bcast p99':>9} {'recv p50/p99':>14} {'lag':>5} {'learner MiB':>11} {'actor MiB':>13} {'cpu train/other/actors':>22} {'actor wakeups/s':>15}"
    for n in counts:
        r = one(n, a.seconds, a.actor_mode, a.matmul, a.learner_args.split())
        benches.append(bench_updates(a.matmul))
        r["bench_around"] = [benches[-2], benches[-1]]
        r["of_bench"] = r["updates_per_s"] / statistics.mean(r["bench_around"])
        rows.append(r)
        if len(rows) == 1:
            print(hdr)
        print(f"{r['actors']:>6} {r['env_steps_per_s']:>11.0f} {r['updates_per_s']:>9.1f} {r['of_bench']:>8.0%} {r['broadcast_p50_ms']:>7.1f}ms {r['broadcast_p99_ms']:>7.1f}ms {r['receive_p50_ms']:>6.1f}/{r['receive_p99_ms']:<5.1f}ms "
              f"{r['policy_lag']:>5.2f} {r['learner_rss_mib']:>11.0f} {r['actor_rss_mean_mib']:>6.0f}/{r['actor_rss_max_mib']:<6.0f} "
              f"{r['cpu_learner_train']:>8.2f}/{r['cpu_learner_other']:.2f}/{r['cpu_actors']:.2f} {r['actor_wakeups_per_s']:>15.0f}", flush=True)
    b1 = benches[-1]
    print(f"learner bench after: {b1:.1f} updates/s; each row's share is of the mean of the benches just before and after it: {' '.join(f'{b:.1f}' for b in benches)}")
    print(f"actor mode: {a.actor_mode}; learner --matmul {a.matmul} {a.learner_args}; broadcast = publication -> applied in the actor; actor MiB = mean/max resident; cpu in cores")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"bench_before": b0, "bench_after": b1, "benches": benches, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
