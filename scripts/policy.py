#!/usr/bin/env python3
"""A maxent policy in Python: load `policy.safetensors`, act, evaluate in gymnasium.

Needs numpy and safetensors only (torch only for `Policy.torch_module()`).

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
import sys

import numpy as np
from safetensors import safe_open


class Policy:
    """A tanh-Gaussian MLP policy loaded from a maxent policy file."""

    def __init__(self, layers, meta, obs_norm=None):
        self.layers = layers  # [(weight [out, in], bias [out])] float32
        self.obs_norm = obs_norm  # (mean [obs_dim], std [obs_dim], clip) float32, or None
        self.env_id = meta["env_id"]
        self.obs_dim = int(meta["obs_dim"])
        self.act_dim = int(meta["act_dim"])
        self.hidden = [int(h) for h in meta["hidden"].split(",") if h]
        self.log_std_min = float(meta["log_std_min"])
        self.log_std_max = float(meta["log_std_max"])
        self.act_low = np.asarray(json.loads(meta["act_low"]), dtype=np.float32)
        self.act_high = np.asarray(json.loads(meta["act_high"]), dtype=np.float32)
        sizes = [self.obs_dim] + self.hidden + [2 * self.act_dim]
        if [w.shape for w, _ in layers] != [(o, i) for i, o in zip(sizes, sizes[1:])]:
            raise ValueError(f"layer shapes {[w.shape for w, _ in layers]} do not match sizes {sizes}")

    @classmethod
    def load(cls, path):
        with safe_open(str(path), framework="numpy") as f:
            meta = f.metadata() or {}
            fmt = meta.get("format")
            if fmt not in ("maxent-policy-v1", "maxent-policy-v2"):
                raise ValueError(f"{path} is not a maxent-policy-v1 or -v2 file (format {fmt!r})")
            n = len([k for k in f.keys() if k.endswith(".weight")])
            layers = [(f.get_tensor(f"l{i}.weight").astype(np.float32), f.get_tensor(f"l{i}.bias").astype(np.float32)) for i in range(n)]
            obs_norm = None
            if fmt == "maxent-policy-v2":
                mean = f.get_tensor("obs_norm.mean").astype(np.float32)
                std = f.get_tensor("obs_norm.std").astype(np.float32)
                obs_norm = (mean, std, np.float32(float(meta["obs_clip"])))
        return cls(layers, meta, obs_norm)

    def head(self, obs):
        """`obs` [n, obs_dim] (or [obs_dim]) -> (mu, log_std), each [n, act_dim], float32."""
        x = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        if x.shape[1] != self.obs_dim:
            raise ValueError(f"observations of {x.shape[1]} values; the policy takes {self.obs_dim}")
        if self.obs_norm is not None:
            mean, std, clip = self.obs_norm
            x = np.clip((x - mean) / std, -clip, clip).astype(np.float32)
        for i, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if i + 1 < len(self.layers):
                x = np.maximum(x, np.float32(0))
        mu, log_std = x[:, : self.act_dim], x[:, self.act_dim :]
        return mu, np.clip(log_std, np.float32(self.log_std_min), np.float32(self.log_std_max))

    def act_unit(self, obs, eps=None, rng=None):
        """Actions in [-1, 1]: tanh(mu) (deterministic), or tanh(mu + exp(log_std) eps)
        with the noise `eps` [n, act_dim] given or drawn from `rng`."""
        mu, log_std = self.head(obs)
        if eps is None and rng is not None:
            eps = rng.standard_normal(mu.shape).astype(np.float32)
        u = mu if eps is None else mu + np.exp(log_std) * np.asarray(eps, dtype=np.float32).reshape(mu.shape)
        return np.tanh(u)

    def scale(self, unit):
        """[-1, 1] -> the env's action bounds (as maxent's actors scale)."""
        return self.act_low + (unit + np.float32(1)) * np.float32(0.5) * (self.act_high - self.act_low)

    def act(self, obs, eps=None, rng=None):
        """Scaled actions; one observation in, one action out."""
        a = self.scale(self.act_unit(obs, eps, rng))
        return a[0] if np.ndim(obs) == 1 else a

    def torch_module(self):
        """The same network as a torch `nn.Module` (`forward(obs) -> (mu, log_std)`)."""
        import torch

        policy = self

        class TorchPolicy(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.layers = torch.nn.ModuleList()
                for w, b in policy.layers:
                    lin = torch.nn.Linear(w.shape[1], w.shape[0])
                    with torch.no_grad():
                        lin.weight.copy_(torch.from_numpy(w))
                        lin.bias.copy_(torch.from_numpy(b))
                    self.layers.append(lin)

            def forward(self, obs):
                x = obs
                if policy.obs_norm is not None:
                    mean, std, clip = policy.obs_norm
                    x = ((x - torch.from_numpy(mean)) / torch.from_numpy(std)).clamp(-float(clip), float(clip))
                for i, lin in enumerate(self.layers):
                    x = lin(x)
                    if i + 1 < len(self.layers):
                        x = torch.relu(x)
                mu, log_std = x[..., : policy.act_dim], x[..., policy.act_dim :]
                return mu, log_std.clamp(policy.log_std_min, policy.log_std_max)

        return TorchPolicy()


def evaluate(policy, env_id, episodes, seed, starts=None):
    """Deterministic episodes in gymnasium; returns (returns, lengths).
    `starts`: (init_qpos, init_qvel) per episode, set after each reset."""
    import gymnasium as gym

    env = gym.make(env_id)
    returns, lengths = [], []
    if starts is not None:
        episodes = len(starts[0])
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed if ep == 0 else None)
        if starts is not None:
            env.unwrapped.set_state(starts[0][ep].copy(), starts[1][ep].copy())
            obs = env.unwrapped._get_obs()
        total, n, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
            total += float(reward)
            n += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(n)
    env.close()
    return returns, lengths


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
