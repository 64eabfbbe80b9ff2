#!/usr/bin/env python3
"""A maxent policy in Python: load `policy.safetensors`, act, evaluate in gymnasium.

Needs numpy only (torch only for `Policy.torch_module()`); the maths are the Python
actor package's (`python/maxent_actor/policy.py`).

    from policy import Policy
    pi = Policy.load("runs/main/policy.safetensors")
    action = pi.act(obs)                      # deterministic: tanh(mu), scaled to the env's bounds
    action = pi.act(obs, rng=np.random.default_rng(0))   # a sample: tanh(mu + sigma * eps)

Command line:

    python scripts/policy.py info POLICY
    python scripts/policy.py eval POLICY --env Hopper-v5 --episodes 10 --seed 0
    python scripts/policy.py act POLICY --obs OBS.npy [--eps EPS.npy]   # prints the actions as JSON
                                                  # (or --obs IN.npz holding `obs` and `eps`)

The file (maxent-policy-v1 or -v2, see proto/src/policy.rs): `l{i}.weight`
`[out, in]` and `l{i}.bias` `[out]` for each layer of an MLP with ReLU
between layers; the last layer's output is `[mu (act_dim) | log_std
(act_dim)]`, log_std clamped to [log_std_min, log_std_max]; metadata:
env_id, obs_dim, act_dim, hidden, log_std_min/max, act_low/high. A v2
file (`--normalize-obs`) also holds `obs_norm.mean` and `obs_norm.std`
[obs_dim] and `obs_clip`: its input is clip((obs - mean) / std, -obs_clip,
obs_clip). Every computation is in float32, as in maxent's actors.

`eval` seeds the first reset with --seed and lets later resets continue the
env's generator. maxent's envs draw their reset noise from their own
generator, not numpy's, so the same seed gives other start states; for the
same start states as maxent, pass `--starts REC.npz`, a recording from
`actor rollout --record REC.npz` (one episode per recorded start state):

    actor rollout --env InvertedPendulum-v5 --policy P --episodes 5 --seed 3 --record rec.npz
    python scripts/policy.py eval P --starts rec.npz      # the same returns
"""
import argparse
import json
import os
import sys

import numpy as np

# The maths live in the Python actor package (python/maxent_actor/policy.py);
# this script runs from a checkout without installing it.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python"))
from maxent_actor.policy import Policy, evaluate  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    i = sub.add_parser("info", help="print the policy's metadata")
    i.add_argument("policy")
    e = sub.add_parser("eval", help="deterministic episodes in gymnasium")
    e.add_argument("policy")
    e.add_argument("--env", help="Gymnasium id (default: the policy's env)")
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--starts", help="start states from a maxent recording (actor rollout --record): one episode each")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    a = sub.add_parser("act", help="actions for observations in a .npy file, as JSON")
    a.add_argument("policy")
    a.add_argument("--obs", required=True, help=".npy of [n, obs_dim] float32, or an .npz with `obs` (and `eps`)")
    a.add_argument("--eps", help=".npy of [n, act_dim] noise (default: deterministic)")
    args = p.parse_args(argv)
    try:
        pi = Policy.load(args.policy)
    except (OSError, ValueError) as err:
        print(f"policy.py: cannot load {args.policy}: {err}", file=sys.stderr)
        return 2
    if args.cmd == "info":
        print(json.dumps({"env_id": pi.env_id, "obs_dim": pi.obs_dim, "act_dim": pi.act_dim, "hidden": pi.hidden}))
    elif args.cmd == "eval":
        env_id = args.env or pi.env_id
        starts = None
        if args.starts:
            rec = np.load(args.starts)
            if str(rec["env_id"]) != env_id:
                print(f"policy.py: {args.starts} is a recording of {rec['env_id']}, not {env_id}", file=sys.stderr)
                return 2
            starts = (rec["init_qpos"], rec["init_qvel"])
        returns, lengths = evaluate(pi, env_id, args.episodes, args.seed, starts)
        if args.json:
            print(json.dumps({"env": env_id, "returns": returns, "lengths": lengths, "mean_return": float(np.mean(returns))}))
        else:
            for k, (r, n) in enumerate(zip(returns, lengths)):
                print(f"episode {k}: return {r:.6f} length {n}")
            print(f"mean return over {len(returns)} episodes: {np.mean(returns):.3f}")
    else:
        data = np.load(args.obs)
        if isinstance(data, np.lib.npyio.NpzFile):  # an .npz with `obs` (and `eps`)
            obs, eps = data["obs"], (data["eps"] if "eps" in data.files else None)
        else:
            obs, eps = data, None
        if args.eps is not None:
            eps = np.load(args.eps)
        obs = obs.astype(np.float32)
        eps = None if eps is None else eps.astype(np.float32)
        unit = pi.act_unit(obs, eps)
        print(json.dumps({"unit": unit.tolist(), "scaled": pi.scale(unit).tolist()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
