#!/usr/bin/env python3
"""Runs CleanRL's SAC, changed only for gymnasium 1.x, as the protocol's peer run (issue 24, item 4).

    python3 scripts/peer-cleanrl.py --cleanrl CLEANRL --env HalfCheetah-v5 --seed 2 \\
        --steps 100000 --runs RUNS_DIR [--python PY]

CLEANRL is a clone of github.com/vwxyzjn/cleanrl (a work tree, or a bare
git directory with --commit; default commit fe8d8a03c41a, the one the
committed peer cells ran). No CleanRL code is in this repository: this
script reads `cleanrl/sac_continuous_action.py` and
`cleanrl_utils/buffers.py` from that clone, makes the four changes that
docs/results/protocol/peer-cleanrl/README.md lists (each an exact text
replacement that must match once, or the script stops and says which), and
runs the result in `RUNS_DIR/<env>-seed<S>/` with CleanRL's defaults and
only `--env-id`, `--seed`, `--total-timesteps` and `--no-cuda` passed, on
one CPU thread (OMP/MKL_NUM_THREADS=1). Each finished training episode is
appended to `episodes.csv` there, `run.json` records what ran and where
(the CleanRL commit, the four changes, the command, the CPU model, the
interpreter's torch, gymnasium, mujoco and numpy versions, the start time),
and `done` is written when the run ends; `scripts/peer-import.py RUNS_DIR
docs/results/protocol/peer-cleanrl` turns the folders into cells. A run cannot resume (CleanRL has no checkpoints): a
folder without `done` is started again from step 0.

PY needs torch, gymnasium 1.x with its MuJoCo envs, tyro and tensorboard,
e.g. `.venv-torch/bin/python -m pip install gymnasium==1.4.0 mujoco==3.17.0
imageio tyro==1.0.17 tensorboard` after scripts/bench-learner.sh made
.venv-torch (torch 2.15.0, numpy 2.4.6).
Python 3 standard library only.
"""
import argparse
import datetime
import hashlib
import json
import os
import shutil
import subprocess
import sys

from benchlib import cpu_id, cpu_model, cpuinfo

DEFAULT_COMMIT = "fe8d8a03c41a7ef5b523e2e354bd01c363e786bb"

# (what the change is for, the text in the script, what it becomes)
CHANGES = [
    (
        "1. same-step autoreset (gymnasium 1.x resets on the next step by default)",
        "for i in range(args.num_envs)]\n    )",
        "for i in range(args.num_envs)],\n"
        "        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,\n    )",
    ),
    (
        "2. episode statistics from final_info's arrays (a dict of arrays in 1.x); "
        "4. each logged episode appended to $EPISODES_CSV",
        '        if "final_info" in infos:\n'
        '            for info in infos["final_info"]:\n'
        "                if info is not None:\n"
        "                    print(f\"global_step={global_step}, episodic_return={info['episode']['r']}\")\n"
        '                    writer.add_scalar("charts/episodic_return", info["episode"]["r"], global_step)\n'
        '                    writer.add_scalar("charts/episodic_length", info["episode"]["l"], global_step)\n'
        "                    break\n",
        '        if "final_info" in infos and "episode" in infos["final_info"]:\n'
        '            for i in np.flatnonzero(infos["final_info"]["_episode"]):\n'
        '                info = {"episode": {k: v[i] for k, v in infos["final_info"]["episode"].items()}}\n'
        "                print(f\"global_step={global_step}, episodic_return={info['episode']['r']}\")\n"
        '                writer.add_scalar("charts/episodic_return", info["episode"]["r"], global_step)\n'
        '                writer.add_scalar("charts/episodic_length", info["episode"]["l"], global_step)\n'
        '                if os.environ.get("EPISODES_CSV"):\n'
        '                    with open(os.environ["EPISODES_CSV"], "a") as f:\n'
        "                        f.write(f\"{global_step},{float(info['episode']['r'])!r},{int(info['episode']['l'])}\\n\")\n"
        "                break\n",
    ),
    (
        "3. final_observation is final_obs in 1.x",
        'infos["final_observation"][idx]',
        'infos["final_obs"][idx]',
    ),
]


def source(cleanrl, commit, path):
    """One file of the clone: from its work tree, or from `commit` of a (bare) git directory."""
    if os.path.exists(os.path.join(cleanrl, path)) and commit is None:
        with open(os.path.join(cleanrl, path)) as f:
            return f.read()
    return subprocess.run(
        ["git", "--git-dir", git_dir(cleanrl), "show", f"{commit or DEFAULT_COMMIT}:{path}"],
        check=True, capture_output=True, text=True,
    ).stdout


def git_dir(cleanrl):
    dot_git = os.path.join(cleanrl, ".git")
    return dot_git if os.path.exists(dot_git) else cleanrl


def patched(script):
    for why, old, new in CHANGES:
        n = script.count(old)
        if n != 1:
            sys.exit(f"peer-cleanrl: change {why!r}: its text occurs {n} times in the script, not once "
                     "(another CleanRL commit? pass --commit)")
        script = script.replace(old, new)
    return script


def resolved_commit(cleanrl, commit):
    """The commit `source` reads: the given one, the work tree's HEAD, or the default."""
    if commit is None and os.path.exists(os.path.join(cleanrl, "cleanrl", "sac_continuous_action.py")):
        head = subprocess.run(["git", "--git-dir", git_dir(cleanrl), "rev-parse", "HEAD"],
                              capture_output=True, text=True).stdout.strip()
        return f"{head or '?'} (its work tree)"
    return commit or DEFAULT_COMMIT


def sha256(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def describe(python, commit, cmd, run="."):
    """What `run.json` records: the peer's code, its versions, the machine, the start time."""
    probe = ("import json, importlib.metadata as m; print(json.dumps({k: m.version(k) for k in "
             "('torch', 'gymnasium', 'mujoco', 'numpy', 'tyro')}))")
    versions = subprocess.run([python, "-c", probe], check=True, capture_output=True, text=True).stdout
    info = cpuinfo()
    return {
        "peer": "CleanRL cleanrl/sac_continuous_action.py",
        "cleanrl_commit": commit,
        "changes": [why for why, _, _ in CHANGES],
        "sha256": {p: sha256(os.path.join(run, p)) for p in ("sac_continuous_action.py", "cleanrl_utils/buffers.py")},
        "command": cmd[1:],
        "threads": 1,
        "cpu": cpu_model(info),
        "cpu_id": cpu_id(info),
        "versions": json.loads(versions),
        # The run starts right after its script is written (peer-import takes
        # the wall-clock from the same file times).
        "started": datetime.datetime.fromtimestamp(os.path.getmtime(os.path.join(run, "sac_continuous_action.py")),
                                                   datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def write_run_json(run, python, commit, cmd):
    with open(os.path.join(run, "run.json"), "w") as f:
        json.dump(describe(python, commit, cmd, run), f, indent=2)
        f.write("\n")


def lower_priority(nice):
    """In the child, after its new session: its nice, and its autogroup's.

    With the kernel's autogroup scheduling, CPU time is shared between
    sessions first and by nice only within one, so a nice-19 process of an
    interactive session still outweighs the protocol's cells (whose driver
    sets its own session's autogroup to 19) about 68 to 1. In a session of its
    own with autogroup nice 19 the run shares the CPU with them as an equal.
    """
    os.nice(nice)
    try:
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(nice))
    except OSError:
        pass  # no autogroups here: nice alone decides


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cleanrl", required=True, help="a clone of vwxyzjn/cleanrl (work tree or bare git dir)")
    p.add_argument("--commit", help=f"the commit to read (default: the work tree, else {DEFAULT_COMMIT[:12]})")
    p.add_argument("--env", required=True, help="a Gymnasium env id, e.g. Hopper-v5")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--steps", type=int, default=100_000, help="--total-timesteps (env steps)")
    p.add_argument("--runs", required=True, help="folder of the runs: RUNS/<env>-seed<S>/ is this one")
    p.add_argument("--python", default=sys.executable, help="the interpreter with torch and gymnasium")
    p.add_argument("--nice", type=int, default=19,
                   help="the run's nice and its session's autogroup nice (default 19: beside the protocol's cells as an equal)")
    a = p.parse_args()
    if a.steps <= 0:
        sys.exit("peer-cleanrl: --steps must be positive")
    if not 0 <= a.nice <= 19:
        sys.exit("peer-cleanrl: --nice must be 0 to 19")
    run = os.path.join(a.runs, f"{a.env}-seed{a.seed}")
    if os.path.exists(os.path.join(run, "done")):
        print(f"{run}: done already")
        return
    shutil.rmtree(run, ignore_errors=True)  # no checkpoints: a partial run starts again
    os.makedirs(os.path.join(run, "cleanrl_utils"))
    with open(os.path.join(run, "sac_continuous_action.py"), "w") as f:
        f.write(patched(source(a.cleanrl, a.commit, "cleanrl/sac_continuous_action.py")))
    with open(os.path.join(run, "cleanrl_utils", "buffers.py"), "w") as f:
        f.write(source(a.cleanrl, a.commit, "cleanrl_utils/buffers.py"))
    open(os.path.join(run, "cleanrl_utils", "__init__.py"), "w").close()
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", EPISODES_CSV="episodes.csv")
    with open(os.path.join(run, "episodes.csv"), "w") as f:
        f.write("global_step,episodic_return,episodic_length\n")
    python = shutil.which(a.python) if os.sep not in a.python else os.path.abspath(a.python)
    if not python:
        sys.exit(f"peer-cleanrl: no interpreter {a.python!r}")
    cmd = [python, "sac_continuous_action.py", "--env-id", a.env, "--seed", str(a.seed),
           "--total-timesteps", str(a.steps), "--no-cuda"]
    write_run_json(run, python, resolved_commit(a.cleanrl, a.commit), cmd)
    with open(os.path.join(run, "log.txt"), "w") as log:
        rc = subprocess.run(cmd, cwd=run, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, preexec_fn=lambda: lower_priority(a.nice)).returncode
    if rc != 0:
        sys.exit(f"peer-cleanrl: {run}: exit {rc}, see log.txt there")
    open(os.path.join(run, "done"), "w").close()
    print(f"{run}: done")


if __name__ == "__main__":
    main()
