"""maxent's wire codec in Python: the bytes of `proto/src/codec.rs`.

A payload is `MAGIC` (4 bytes), the protocol version (u16 little endian),
then the message in bincode 2's standard configuration as serde writes it:

- unsigned integers (u16, u32, u64, usize) as varints: below 251 one byte;
  else a marker (251: u16, 252: u32, 253: u64) and the value little endian;
- f32 and f64 little endian; bool one byte (0 or 1);
- strings and byte strings: a varint length, then the bytes; sequences: a
  varint length, then the items; `Option`: 0, or 1 and the value;
- structs: their fields in order; the `Message` enum: the variant's index
  (a varint) and its struct.

The learner signs `policy`, `control` and `info`: a signed payload is the
codec's bytes, `SIG_MAGIC` and a 64-byte Ed25519 signature (see `sign.py`).

`tests/tests/python_actor.rs` checks this module against golden bytes the
Rust codec writes, both ways, for every message type.
"""
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

MAGIC = b"MXNT"
PROTOCOL_VERSION = 7
MAX_MESSAGE_BYTES = 64 << 20
HEADER = len(MAGIC) + 2
MAX_BATCH = 16_384


class DecodeError(ValueError):
    """A payload that is not a maxent message; `code` as the Rust codec's."""

    def __init__(self, code, detail):
        super().__init__(f"{code}: {detail}")
        self.code = code


# --- bincode 2 primitives -------------------------------------------------


class Writer:
    def __init__(self):
        self.parts = []

    def bytes(self):
        return b"".join(self.parts)

    def varint(self, v):
        if v < 0:
            raise ValueError(f"unsigned value {v} < 0")
        if v < 251:
            self.parts.append(bytes((v,)))
        elif v < 1 << 16:
            self.parts.append(b"\xfb" + v.to_bytes(2, "little"))
        elif v < 1 << 32:
            self.parts.append(b"\xfc" + v.to_bytes(4, "little"))
        elif v < 1 << 64:
            self.parts.append(b"\xfd" + v.to_bytes(8, "little"))
        else:
            raise ValueError(f"unsigned value {v} beyond u64")

    def boolean(self, b):
        self.parts.append(b"\x01" if b else b"\x00")

    def f64(self, x):
        self.parts.append(np.array(x, dtype="<f8").tobytes())

    def string(self, s):
        b = s.encode("utf-8")
        self.varint(len(b))
        self.parts.append(b)

    def byte_string(self, b):
        self.varint(len(b))
        self.parts.append(bytes(b))

    def option(self, v, write):
        if v is None:
            self.parts.append(b"\x00")
        else:
            self.parts.append(b"\x01")
            write(v)

    def f32_seq(self, a):
        a = np.ascontiguousarray(a, dtype="<f4").reshape(-1)
        self.varint(a.size)
        self.parts.append(a.tobytes())

    def f32(self, x):
        self.parts.append(np.array(x, dtype="<f4").tobytes())

    def bool_seq(self, a):
        a = np.asarray(a, dtype=bool).reshape(-1)
        self.varint(a.size)
        self.parts.append(a.astype(np.uint8).tobytes())

    def varint_seq(self, a):
        """A sequence of unsigned integers (u16, u32 or u64), each a varint."""
        a = np.asarray(a, dtype=np.uint64).reshape(-1)
        self.varint(a.size)
        if a.size == 0:
            return
        if int(a.max()) < 251:  # the common case: one byte each
            self.parts.append(a.astype(np.uint8).tobytes())
            return
        for v in a.tolist():
            self.varint(v)

    def seq(self, items, write):
        self.varint(len(items))
        for x in items:
            write(x)


class Reader:
    def __init__(self, buf):
        self.buf = memoryview(buf)
        self.pos = 0

    def take(self, n):
        if n < 0 or self.pos + n > len(self.buf):
            raise DecodeError("decode/malformed", f"needs {n} more bytes at offset {self.pos}, {len(self.buf) - self.pos} left")
        b = self.buf[self.pos : self.pos + n]
        self.pos += n
        return b

    def varint(self, bits=64):
        m = self.take(1)[0]
        if m < 251:
            v = m
        elif m == 251:
            v = int.from_bytes(self.take(2), "little")
        elif m == 252:
            v = int.from_bytes(self.take(4), "little")
        elif m == 253:
            v = int.from_bytes(self.take(8), "little")
        else:
            raise DecodeError("decode/malformed", f"varint marker {m} at offset {self.pos - 1}")
        if v >= 1 << bits:
            raise DecodeError("decode/malformed", f"{v} does not fit u{bits}")
        return v

    def length(self):
        n = self.varint()
        if n > MAX_MESSAGE_BYTES:
            raise DecodeError("decode/malformed", f"length {n} beyond the limit")
        return n

    def boolean(self):
        b = self.take(1)[0]
        if b > 1:
            raise DecodeError("decode/malformed", f"bool byte {b}")
        return b == 1

    def f32(self):
        return float(np.frombuffer(self.take(4), dtype="<f4")[0])

    def f64(self):
        return float(np.frombuffer(self.take(8), dtype="<f8")[0])

    def string(self):
        n = self.length()
        try:
            return bytes(self.take(n)).decode("utf-8")
        except UnicodeDecodeError as e:
            raise DecodeError("decode/malformed", f"string: {e}") from None

    def byte_string(self):
        return bytes(self.take(self.length()))

    def option(self, read):
        tag = self.take(1)[0]
        if tag == 0:
            return None
        if tag == 1:
            return read()
        raise DecodeError("decode/malformed", f"option tag {tag}")

    def f32_seq(self):
        n = self.length()
        return np.frombuffer(self.take(4 * n), dtype="<f4").astype(np.float32)

    def bool_seq(self):
        n = self.length()
        raw = np.frombuffer(self.take(n), dtype=np.uint8)
        if raw.size and int(raw.max()) > 1:
            raise DecodeError("decode/malformed", "bool byte above 1")
        return raw.astype(bool)

    def varint_seq(self, bits, dtype):
        n = self.length()
        out = np.empty(n, dtype=dtype)
        for k in range(n):
            out[k] = self.varint(bits)
        return out

    def seq(self, read):
        n = self.length()
        return [read() for _ in range(n)]


# --- the messages (proto/src/msg.rs, field for field) ----------------------


@dataclass
class EnvSpec:
    id: str
    obs_dim: int
    act_dim: int
    act_low: List[float]
    act_high: List[float]
    max_episode_steps: int
    max_reward: Optional[float] = None
    obs_bound: Optional[float] = None
    reward_bound: Optional[float] = None

    def write(self, w):
        w.string(self.id)
        w.varint(self.obs_dim)
        w.varint(self.act_dim)
        w.f32_seq(self.act_low)
        w.f32_seq(self.act_high)
        w.varint(self.max_episode_steps)
        w.option(self.max_reward, w.f64)
        w.option(self.obs_bound, w.f32)
        w.option(self.reward_bound, w.f32)

    @staticmethod
    def read(r):
        return EnvSpec(r.string(), r.varint(), r.varint(), r.f32_seq().tolist(), r.f32_seq().tolist(), r.varint(32), r.option(r.f64), r.option(r.f32), r.option(r.f32))

    def describe(self):
        """The spec in one line, as the Rust `EnvSpec::describe`."""
        s = f"obs_dim {self.obs_dim}, act_dim {self.act_dim}, act_low {fmt_f32s(self.act_low)}, act_high {fmt_f32s(self.act_high)}, max_episode_steps {self.max_episode_steps}"
        return s


def fmt_f32s(v):
    return "[" + ", ".join(repr(float(np.float32(x))) for x in v) + "]"


@dataclass
class Hello:
    actor_id: str
    n_envs: int
    eval: bool

    def write(self, w):
        w.string(self.actor_id)
        w.varint(self.n_envs)
        w.boolean(self.eval)

    @staticmethod
    def read(r):
        return Hello(r.string(), r.varint(32), r.boolean())


@dataclass
class Lockstep:
    actors: List[str]
    envs: int
    sync_ticks: int
    start_steps: int
    checkpoint_ticks: int
    start_tick: int
    states: List[str]

    def write(self, w):
        w.seq(self.actors, w.string)
        w.varint(self.envs)
        w.varint(self.sync_ticks)
        w.varint(self.start_steps)
        w.varint(self.checkpoint_ticks)
        w.varint(self.start_tick)
        w.seq(self.states, w.string)

    @staticmethod
    def read(r):
        return Lockstep(r.seq(r.string), r.varint(32), r.varint(), r.varint(), r.varint(), r.varint(), r.seq(r.string))


@dataclass
class RunInfo:
    run: str
    spec: EnvSpec
    algo: str
    hidden: List[int]
    seed: int
    epoch: int
    lockstep: Optional[Lockstep] = None

    def write(self, w):
        w.string(self.run)
        self.spec.write(w)
        w.string(self.algo)
        w.varint_seq(self.hidden)
        w.varint(self.seed)
        w.varint(self.epoch)
        w.option(self.lockstep, lambda l: l.write(w))

    @staticmethod
    def read(r):
        return RunInfo(r.string(), EnvSpec.read(r), r.string(), r.varint_seq(32, np.uint32).tolist(), r.varint(), r.varint(), r.option(lambda: Lockstep.read(r)))


@dataclass
class TransitionBatch:
    actor_id: str
    seq: int
    incarnation: int
    policy_version: int
    obs: np.ndarray  # [n * obs_dim] float32
    actions: np.ndarray  # [n * act_dim] float32, in [-1, 1]
    rewards: np.ndarray  # [n] float32
    next_obs: np.ndarray  # [n * obs_dim] float32
    terminated: np.ndarray  # [n] bool
    truncated: np.ndarray  # [n] bool: the time limit ended the episode (it bootstraps)
    env_index: np.ndarray  # [n] u16
    episode_step: np.ndarray  # [n] u32
    lockstep_state: Optional[str] = None

    def __len__(self):
        return len(self.rewards)

    def write(self, w):
        w.string(self.actor_id)
        w.varint(self.seq)
        w.varint(self.incarnation)
        w.varint(self.policy_version)
        w.f32_seq(self.obs)
        w.f32_seq(self.actions)
        w.f32_seq(self.rewards)
        w.f32_seq(self.next_obs)
        w.bool_seq(self.terminated)
        w.bool_seq(self.truncated)
        w.varint_seq(self.env_index)
        w.varint_seq(self.episode_step)
        w.option(self.lockstep_state, w.string)

    @staticmethod
    def read(r):
        return TransitionBatch(
            r.string(), r.varint(), r.varint(), r.varint(),
            r.f32_seq(), r.f32_seq(), r.f32_seq(), r.f32_seq(),
            r.bool_seq(), r.bool_seq(), r.varint_seq(16, np.uint16), r.varint_seq(32, np.uint32),
            r.option(r.string),
        )

    def __eq__(self, o):
        if not isinstance(o, TransitionBatch):
            return NotImplemented
        same = lambda a, b: np.array_equal(np.asarray(a), np.asarray(b))
        return (self.actor_id, self.seq, self.incarnation, self.policy_version, self.lockstep_state) == (
            o.actor_id, o.seq, o.incarnation, o.policy_version, o.lockstep_state
        ) and all(same(getattr(self, f), getattr(o, f)) for f in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated", "env_index", "episode_step"))


@dataclass
class PolicyWeights:
    epoch: int
    version: int
    updates: int
    published_us: int
    safetensors: bytes

    def write(self, w):
        for v in (self.epoch, self.version, self.updates, self.published_us):
            w.varint(v)
        w.byte_string(self.safetensors)

    @staticmethod
    def read(r):
        return PolicyWeights(r.varint(), r.varint(), r.varint(), r.varint(), r.byte_string())


@dataclass
class EpisodeResult:
    actor_id: str
    episode_return: float
    length: int
    eval: bool
    policy_version: int

    def write(self, w):
        w.string(self.actor_id)
        w.f64(self.episode_return)
        w.varint(self.length)
        w.boolean(self.eval)
        w.varint(self.policy_version)

    @staticmethod
    def read(r):
        return EpisodeResult(r.string(), r.f64(), r.varint(32), r.boolean(), r.varint())


@dataclass
class Ack:
    actor_id: str
    incarnation: int
    next_seq: int

    def write(self, w):
        w.string(self.actor_id)
        w.varint(self.incarnation)
        w.varint(self.next_seq)

    @staticmethod
    def read(r):
        return Ack(r.string(), r.varint(), r.varint())


@dataclass
class Control:
    epoch: int
    warmup: bool
    paused: bool
    policy_version: int
    inserted: int
    updates: int
    acks: List[Ack] = field(default_factory=list)
    window: int = 0

    def write(self, w):
        w.varint(self.epoch)
        w.boolean(self.warmup)
        w.boolean(self.paused)
        w.varint(self.policy_version)
        w.varint(self.inserted)
        w.varint(self.updates)
        w.seq(self.acks, lambda a: a.write(w))
        w.varint(self.window)

    @staticmethod
    def read(r):
        return Control(r.varint(), r.boolean(), r.boolean(), r.varint(), r.varint(), r.varint(), r.seq(lambda: Ack.read(r)), r.varint())


# The variants of `Message`, in the Rust enum's order.
VARIANTS = [Hello, RunInfo, TransitionBatch, PolicyWeights, EpisodeResult, Control]
KINDS = {Hello: "hello", RunInfo: "run_info", TransitionBatch: "transitions", PolicyWeights: "policy", EpisodeResult: "episode", Control: "control"}


def encode(msg):
    """The payload of a message (one of `VARIANTS`)."""
    w = Writer()
    w.parts.append(MAGIC + PROTOCOL_VERSION.to_bytes(2, "little"))
    w.varint(VARIANTS.index(type(msg)))
    msg.write(w)
    return w.bytes()


def decode(payload):
    """The message of a payload, or `DecodeError` with the Rust codec's code."""
    b = bytes(payload)
    if len(b) < HEADER:
        raise DecodeError("decode/too_short", f"payload of {len(b)} bytes is shorter than the header")
    if len(b) > MAX_MESSAGE_BYTES + HEADER:
        raise DecodeError("decode/too_large", f"payload of {len(b)} bytes exceeds the limit")
    if b[:4] != MAGIC:
        raise DecodeError("decode/bad_magic", "payload does not start with the maxent magic")
    v = int.from_bytes(b[4:6], "little")
    if v != PROTOCOL_VERSION:
        raise DecodeError("decode/protocol_version", f"protocol version {v}, this build speaks {PROTOCOL_VERSION}")
    r = Reader(b[HEADER:])
    k = r.varint(32)
    if k >= len(VARIANTS):
        raise DecodeError("decode/malformed", f"message variant {k}")
    msg = VARIANTS[k].read(r)
    if r.pos != len(r.buf):
        raise DecodeError("decode/trailing_bytes", f"{len(r.buf) - r.pos} trailing bytes after the message")
    return msg


def kind(msg):
    return KINDS[type(msg)]
