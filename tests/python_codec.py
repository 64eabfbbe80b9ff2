"""The Python actor's codec against the Rust codec's golden bytes (run by
tests/tests/python_actor.rs, which writes DIR).

For each DIR/<name>.bin (the Rust codec's bytes) and DIR/<name>.json (the
same message as serde_json writes it):
- decode the bytes: the message must equal the JSON's;
- encode the JSON's message: the bytes must equal the Rust bytes;
- write DIR/py-<name>.bin from the JSON alone (the Rust test decodes it).
Then DIR/signed.bin must open with DIR/learner-sign.pub for run "golden",
and DIR/tampered.bin, another run, and an unsigned payload must not.
Prints one line per message; exits non-zero on the first difference.
"""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python"))
from maxent_actor import codec, sign  # noqa: E402

f32 = lambda v: [float(np.float32(x)) for x in v]


def spec(d):
    return codec.EnvSpec(d["id"], d["obs_dim"], d["act_dim"], f32(d["act_low"]), f32(d["act_high"]), d["max_episode_steps"],
                         d["max_reward"], None if d["obs_bound"] is None else float(np.float32(d["obs_bound"])),
                         None if d["reward_bound"] is None else float(np.float32(d["reward_bound"])))


def from_json(j):
    (variant, d), = j.items()
    if variant == "Hello":
        return codec.Hello(d["actor_id"], d["n_envs"], d["eval"])
    if variant == "RunInfo":
        l = d["lockstep"]
        lock = None if l is None else codec.Lockstep(l["actors"], l["envs"], l["sync_ticks"], l["start_steps"], l["checkpoint_ticks"], l["start_tick"], l["states"])
        return codec.RunInfo(d["run"], spec(d["spec"]), d["algo"], d["hidden"], d["seed"], d["epoch"], lock)
    if variant == "Transitions":
        a = lambda k, t: np.asarray(d[k], dtype=t)
        return codec.TransitionBatch(d["actor_id"], d["seq"], d["incarnation"], d["policy_version"], a("obs", np.float32), a("actions", np.float32),
                                     a("rewards", np.float32), a("next_obs", np.float32), a("terminated", bool), a("truncated", bool),
                                     a("env_index", np.uint16), a("episode_step", np.uint32), d["lockstep_state"])
    if variant == "Policy":
        return codec.PolicyWeights(d["epoch"], d["version"], d["updates"], d["published_us"], bytes(d["safetensors"]))
    if variant == "Episode":
        return codec.EpisodeResult(d["actor_id"], d["episode_return"], d["length"], d["eval"], d["policy_version"])
    if variant == "Control":
        return codec.Control(d["epoch"], d["warmup"], d["paused"], d["policy_version"], d["inserted"], d["updates"],
                             [codec.Ack(a["actor_id"], a["incarnation"], a["next_seq"]) for a in d["acks"]], d["window"])
    raise SystemExit(f"unknown variant {variant}")


def main(d):
    names = sorted(n[:-4] for n in os.listdir(d) if n.endswith(".bin") and not n.startswith("py-") and n not in ("signed.bin", "tampered.bin"))
    if not names:
        raise SystemExit(f"no golden messages in {d}")
    for n in names:
        rust = open(os.path.join(d, n + ".bin"), "rb").read()
        want = from_json(json.load(open(os.path.join(d, n + ".json"))))
        got = codec.decode(rust)
        if got != want:
            raise SystemExit(f"{n}: decoded {got!r}\n  expected {want!r}")
        ours = codec.encode(want)
        if ours != rust:
            k = next((i for i, (a, b) in enumerate(zip(ours, rust)) if a != b), min(len(ours), len(rust)))
            raise SystemExit(f"{n}: encoded {len(ours)} bytes, Rust {len(rust)}; first difference at byte {k}")
        with open(os.path.join(d, f"py-{n}.bin"), "wb") as f:
            f.write(ours)
        print(f"{n}: {len(rust)} bytes, equal both ways")
    # Errors carry the Rust codec's codes.
    for bad, code in [(b"MX", "decode/too_short"), (b"XXXX\x07\x00\x00", "decode/bad_magic"), (b"MXNT\x06\x00\x00", "decode/protocol_version"),
                      (rust + b"\x00", "decode/trailing_bytes"), (rust[:-1], "decode/malformed")]:
        try:
            codec.decode(bad)
            raise SystemExit(f"{bad[:12]!r} decoded; expected {code}")
        except codec.DecodeError as e:
            if e.code != code:
                raise SystemExit(f"{bad[:12]!r}: {e.code}, expected {code}")
    pub = open(os.path.join(d, "learner-sign.pub")).read()
    signed = open(os.path.join(d, "signed.bin"), "rb").read()
    body = sign.Verifier(pub, "golden").open(signed)
    if not isinstance(codec.decode(body), codec.Control):
        raise SystemExit("the signed payload is not the Rust control")
    for what, payload, run, code in [("tampered", open(os.path.join(d, "tampered.bin"), "rb").read(), "golden", "sig/bad"),
                                     ("another run", signed, "other", "sig/bad"), ("unsigned", body, "golden", "sig/missing")]:
        try:
            sign.Verifier(pub, run).open(payload)
            raise SystemExit(f"{what}: opened")
        except sign.SignError as e:
            if e.code != code:
                raise SystemExit(f"{what}: {e.code}, expected {code}")
    print("signatures: the learner's verifies, a tampered one, another run's and none do not")
    # Policy files from the network, malformed in every way the header allows: a ValueError each (the actor counts policy/bad_file), never another error.
    from maxent_actor.policy import Policy
    st = lambda header, payload=b"": (lambda h: len(h).to_bytes(8, "little") + h + payload)(json.dumps(header).encode())
    v1 = {"format": "maxent-policy-v1", "env_id": "X", "obs_dim": "1", "act_dim": "1", "hidden": "", "log_std_min": "-5", "log_std_max": "2", "act_low": "[-1]", "act_high": "[1]"}
    hostile = [b"", b"\xff" * 7, (10**9).to_bytes(8, "little"), st([1]), st({"__metadata__": [1]}), st({"__metadata__": {"format": 5}}),
               st({"__metadata__": v1, "l0.weight": {"dtype": "F32", "data_offsets": 5, "shape": [2, 1]}}, b"\0" * 8),
               st({"__metadata__": v1, "l0.weight": {"dtype": "F32", "data_offsets": [0, 8], "shape": [[2], 1]}}, b"\0" * 8),
               st({"__metadata__": dict(v1, hidden=3)}), st({"__metadata__": dict(v1, act_low='["a"]')}), st({"__metadata__": dict(v1, act_low="5")}),
               st({"__metadata__": v1, "l0.weight": {"dtype": "F32", "data_offsets": [0, 8], "shape": [2, 1]}, "l0.bias": {"dtype": "F32", "data_offsets": [8, 16], "shape": [2]}},
                  np.array([np.nan, 0, 0, 0], dtype="<f4").tobytes()),
               (100_000).to_bytes(8, "little") + b"[" * 100_000]
    for k, h in enumerate(hostile):
        try:
            Policy.from_bytes(h)
            raise SystemExit(f"hostile policy file {k} was accepted")
        except ValueError:
            pass
    print(f"{len(hostile)} malformed policy files: each refused with a ValueError")


if __name__ == "__main__":
    main(sys.argv[1])
