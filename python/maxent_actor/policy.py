"""maxent's policy in numpy: the actors' maths (`proto/src/policy.rs`).

The file (maxent-policy-v1 or -v2): `l{i}.weight` `[out, in]` and
`l{i}.bias` `[out]` for each layer of an MLP with ReLU between layers; the
last layer's output is `[mu (act_dim) | log_std (act_dim)]`, log_std clamped
to [log_std_min, log_std_max]; metadata: env_id, obs_dim, act_dim, hidden,
log_std_min/max, act_low/high. A v2 file (`--normalize-obs`) also holds
`obs_norm.mean` and `obs_norm.std` [obs_dim] and `obs_clip`: its input is
clip((obs - mean) / std, -obs_clip, obs_clip). Every computation is in
float32, as in maxent's actors.

    from maxent_actor.policy import Policy
    pi = Policy.load("runs/main/policy.safetensors")
    action = pi.act(obs)                      # deterministic: tanh(mu), scaled to the env's bounds
    action = pi.act(obs, rng=np.random.default_rng(0))   # a sample: tanh(mu + sigma * eps)
"""
import json

import numpy as np

MAX_LAYERS = 16
MAX_WIDTH = 65_536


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
        if [w.shape for w, _ in layers] != [(o, i) for i, o in zip(sizes, sizes[1:])] or [b.shape for _, b in layers] != [(o,) for o in sizes[1:]]:
            raise ValueError(f"layer shapes {[w.shape for w, _ in layers]} do not match sizes {sizes}")

    @classmethod
    def load(cls, path):
        with open(path, "rb") as f:
            data = f.read()
        try:
            return cls.from_bytes(data)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None

    @classmethod
    def from_bytes(cls, data):
        """A policy from a policy file's bytes (as the learner broadcasts them),
        checked as the Rust actor checks one (`PolicyNet::from_safetensors`):
        its format, sizes in range, finite f32 (or f16) tensors of the MLP's
        shapes, a valid normalisation; else `ValueError` (whatever is wrong
        with the file: it comes from the network)."""
        try:
            return cls._from_bytes(data)
        except ValueError:
            raise
        except Exception as e:  # a header of the wrong types, nested too deep, ...
            raise ValueError(f"malformed policy file ({type(e).__name__}: {str(e)[:200]})") from None

    @classmethod
    def _from_bytes(cls, data):
        data = bytes(data)
        if len(data) < 8:
            raise ValueError("not a safetensors file (too short)")
        n = int.from_bytes(data[:8], "little")
        if n > len(data) - 8:
            raise ValueError("not a safetensors file (its header runs past the end)")
        try:
            header = json.loads(data[8 : 8 + n])
        except (ValueError, UnicodeDecodeError) as e:
            raise ValueError(f"not a safetensors file ({e})") from None
        if not isinstance(header, dict):
            raise ValueError("not a safetensors file (its header is not an object)")
        meta = header.pop("__metadata__", None) or {}
        if not isinstance(meta, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
            raise ValueError("the metadata is not a map of strings")
        fmt = meta.get("format")
        if fmt not in ("maxent-policy-v1", "maxent-policy-v2"):
            raise ValueError(f"not a maxent-policy-v1 or -v2 file (format {fmt!r})")
        for k in ("env_id", "obs_dim", "act_dim", "hidden", "log_std_min", "log_std_max", "act_low", "act_high"):
            if k not in meta:
                raise ValueError(f"metadata lacks {k}")
        tensors = {}
        payload = memoryview(data)[8 + n :]
        for name, t in header.items():
            if not isinstance(t, dict) or t.get("dtype") not in ("F32", "F16"):
                raise ValueError(f"tensor {name[:32]} is neither f32 nor f16")
            offsets, shape = t.get("data_offsets"), t.get("shape", [])
            if not (isinstance(offsets, list) and len(offsets) == 2 and all(isinstance(o, int) for o in offsets)):
                raise ValueError(f"tensor {name[:32]}: bad data_offsets")
            if not (isinstance(shape, list) and all(isinstance(d, int) and d >= 0 for d in shape)):
                raise ValueError(f"tensor {name[:32]}: bad shape")
            begin, end_ = offsets
            dtype = "<f4" if t["dtype"] == "F32" else "<f2"
            size = int(np.prod(shape)) if shape else 1
            if not (0 <= begin <= end_ <= len(payload)) or end_ - begin != size * np.dtype(dtype).itemsize:
                raise ValueError(f"tensor {name[:32]}: its bytes do not match its shape")
            v = np.frombuffer(payload[begin:end_], dtype=dtype).astype(np.float32).reshape(shape)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"tensor {name[:32]} holds a NaN or an infinity")
            tensors[name] = v
        try:
            obs_dim, act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
            hidden = [int(h) for h in meta["hidden"].split(",") if h]
            lo, hi = float(meta["log_std_min"]), float(meta["log_std_max"])
            act_low, act_high = json.loads(meta["act_low"]), json.loads(meta["act_high"])
        except (ValueError, TypeError) as e:
            raise ValueError(f"bad metadata ({e})") from None
        if not (0 < obs_dim <= MAX_WIDTH and 0 < act_dim <= MAX_WIDTH):
            raise ValueError("obs_dim/act_dim out of range")
        if len(hidden) > MAX_LAYERS or any(h <= 0 or h > MAX_WIDTH for h in hidden):
            raise ValueError("hidden widths out of range")
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError("log_std_min/log_std_max must be finite with min < max")
        if len(act_low) != act_dim or len(act_high) != act_dim:
            raise ValueError("action bounds do not match act_dim")
        if not all(np.isfinite(l) and np.isfinite(h) and l < h for l, h in zip(act_low, act_high)):
            raise ValueError("action bounds must be finite with low < high")
        layers = []
        for i in range(len(hidden) + 1):
            w, b = tensors.pop(f"l{i}.weight", None), tensors.pop(f"l{i}.bias", None)
            if w is None or b is None:
                raise ValueError(f"layer {i} is missing")
            layers.append((w, b))
        obs_norm = None
        mean, std = tensors.pop("obs_norm.mean", None), tensors.pop("obs_norm.std", None)
        if fmt == "maxent-policy-v2":
            if mean is None or std is None or "obs_clip" not in meta:
                raise ValueError("a v2 policy has obs_norm.mean, obs_norm.std and obs_clip")
            clip = np.float32(float(meta["obs_clip"]))
            if mean.shape != (obs_dim,) or std.shape != (obs_dim,):
                raise ValueError(f"obs_norm has {mean.size} means and {std.size} stds for {obs_dim} observations")
            if not (np.all(std > 0) and np.isfinite(clip) and clip > 0):
                raise ValueError("obs_norm must be finite, with std and obs_clip > 0")
            obs_norm = (mean, std, clip)
        elif mean is not None or std is not None:
            raise ValueError("a v1 policy has no obs_norm tensors")
        if tensors:
            raise ValueError(f"unexpected tensors {sorted(tensors)[:4]}")
        return cls(layers, meta, obs_norm)

    def check_env(self, spec):
        """Raises `ValueError` unless the policy fits an env of `spec` (a
        `codec.EnvSpec`): its sizes, and its action bounds exactly the spec's
        (acting uses the spec's: a file's bounds are never trusted)."""
        if (self.obs_dim, self.act_dim) != (spec.obs_dim, spec.act_dim):
            raise ValueError(f"policy is for {self.env_id} (obs {self.obs_dim}, act {self.act_dim}), the env is {spec.id} (obs {spec.obs_dim}, act {spec.act_dim})")
        low, high = np.asarray(spec.act_low, dtype=np.float32), np.asarray(spec.act_high, dtype=np.float32)
        if not (np.array_equal(self.act_low, low) and np.array_equal(self.act_high, high)):
            raise ValueError(f"action bounds differ from {spec.id}'s")
        self.act_low, self.act_high = low, high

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
