"""The Python actor: steps a Gymnasium vector env for a maxent learner over
zenoh, speaking the wire protocol of the Rust actor (`actor/src/actor/`).

    actor (this)                              zenoh                        learner
    liveliness token      --------- maxent/<run>/alive/<id> --------->  actors alive
    query                 --------- maxent/<run>/info/<id> ---------->  RunInfo (the env spec, its epoch)
    Hello, EpisodeResult  --- maxent/<run>/episodes/<id> (training) ->  counters, returns
                              maxent/<run>/evaluations/<id> (--eval)
    TransitionBatch       --- maxent/<run>/transitions/<id> --------->  ingest gate -> replay
    newest weights        <-------- maxent/<run>/policy --------------  PolicyWeights
                          <--- maxent/<run>/policy/latest/<id> (query)  (on joining, and when back)
    warm-up, acks, window <-------- maxent/<run>/control -------------  Control

Acme's actor seams: `select_action`, `observe_first`, `observe`, `update`.
What the network may change (the run's spec, weights, control) is checked
first, as the Rust actor's `inbound` module does: a `RunInfo` of this run
whose spec passes the same checks and equals this actor's env; weights of
the learner's current epoch, newer than the applied ones, a finite policy
of the run's env; control of the learner's epoch. With `--tls DIR` and the
run's `learner-sign.pub` there, only what the learner signed passes.

Flow control as the Rust actor's: batches are numbered per incarnation
(`seq` from 0), at most `--max-unacked` (or the learner's advised window)
beyond the learner's acknowledgement are in flight, sliding after 2 s
without one while the learner is there; while the learner is away the
batches wait in the outbox (bounded by the same window) and go when it is back.
"""
import json
import logging
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from . import codec
from . import envs as envs_mod
from .codec import Control, EpisodeResult, Hello, PolicyWeights, RunInfo, TransitionBatch
from .policy import Policy
from .sign import VERIFYING_KEY_FILE, SignError, Verifier, body_of

log = logging.getLogger("maxent_actor")

# A learner that is there but has acknowledged nothing new for this long does not hold the actor back.
ACK_TIMEOUT = 2.0
# The learner's largest message, bytes (the codec's limit and some room).
MAX_MESSAGE_BYTES = codec.MAX_MESSAGE_BYTES + 1024
# The learner's default bound on |observation| and |reward| (`--max-abs-value`).
DEFAULT_MAX_ABS = 1e6
# Without a word from the learner this long (its control comes every 200 ms), it is taken as away.
SILENCE = 20.0
# Past the warm-up without weights: ask policy/latest again this often, seconds.
REFETCH_EVERY = 5.0
# The learner's id in the liveliness keys (no actor may take it).
LEARNER_ALIVE_ID = "learner"


def now_us():
    return time.time_ns() // 1000


def fnv1a(s):
    """The Rust actor's stable hash of its id (FNV-1a, 64 bits)."""
    h = 0xCBF29CE484222325
    for b in s.encode():
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def check_id(what, s, extra=""):
    ok = 0 < len(s) <= 64 and all(c.isascii() and (c.isalnum() or c in "-_" + extra) for c in s)
    if not ok:
        raise ValueError(f"{what} {s[:32]!r}: use 1-64 letters, digits, '-', '_'" + (f" or {extra!r}" if extra else ""))


def default_id():
    host = "".join(c for c in os.uname().nodename if c.isascii() and (c.isalnum() or c == "-")) or "actor"
    return f"{host}-py{os.getpid()}"[:64]


class Keys:
    """The run's key expressions (`proto/src/keys.rs`)."""

    def __init__(self, run):
        check_id("run name", run)
        self.run = run

    def __getattr__(self, family):  # transitions, episodes, evaluations, info, alive
        if family in ("transitions", "episodes", "evaluations", "info", "alive"):
            return lambda ident: f"maxent/{self.run}/{family}/{ident}"
        raise AttributeError(family)

    def policy(self):
        return f"maxent/{self.run}/policy"

    def policy_latest(self, ident):
        return f"maxent/{self.run}/policy/latest/{ident}"

    def control(self):
        return f"maxent/{self.run}/control"


class Refusals:
    """Refused inputs by fixed reason code; each code logged once, then counted."""

    def __init__(self):
        self.counts = {}
        self.lock = threading.Lock()

    def count(self, code, what, detail):
        with self.lock:
            n = self.counts.get(code, 0) + 1
            self.counts[code] = n
        if n == 1:
            log.warning("refused %s (%s): %s", what, code, detail)


@dataclass
class ActorConfig:
    """One Python actor process (the Rust actor's `ActorConfig`)."""

    env: str  # a Gymnasium id, or module:factory
    connect: List[str] = field(default_factory=list)  # zenoh endpoints, e.g. tcp/127.0.0.1:7447
    listen: List[str] = field(default_factory=list)
    mode: str = "client"  # zenoh session mode: client (default) or peer
    zenoh_config: Optional[str] = None  # a zenoh JSON5 file (the flags override it)
    tls: Optional[str] = None  # the run's credentials (learner certs --out DIR)
    run: str = "default"
    id: Optional[str] = None  # default: host name and process id
    envs: int = 1  # envs stepped by this actor
    vector: str = "sync"  # sync or async (one process per env) gymnasium vector env
    seed: Optional[int] = None  # default: the run's seed mixed with a hash of the id
    eval: bool = False  # evaluator: one deterministic episode per new policy version, no transitions
    batch_size: int = 64  # transitions per batch
    max_unacked: int = 16  # batches in flight beyond the learner's acknowledgement
    status: Optional[str] = None  # write the counters here as JSON every second
    max_steps: Optional[int] = None  # stop after this many env steps (None: until stopped)
    max_episodes: Optional[int] = None  # stop after this many episodes (an evaluator's, say)
    log_every: float = 5.0  # seconds between progress lines
    multicast_scouting: bool = False
    # Seconds without a word from the learner after which the actor closes its
    # zenoh session and opens a new one (a new zenoh id: a learner still holding
    # the old, half-dead transport cannot swallow the new link); 0: never (the
    # learner is then taken as away after SILENCE seconds). The Rust actor's
    # --relink-after-s.
    relink_after_s: float = 20.0


def zenoh_config(cfg, ident):
    """The zenoh session's configuration, as the Rust actor's (`maxent_net`)."""
    import zenoh

    c = zenoh.Config.from_file(cfg.zenoh_config) if cfg.zenoh_config else zenoh.Config()
    mode = "client" if cfg.tls else cfg.mode
    if mode not in ("client", "peer"):
        raise ValueError(f"--mode {mode!r}: client or peer")
    c.insert_json5("mode", json.dumps(mode))
    if cfg.connect:
        c.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    if cfg.listen:
        c.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    c.insert_json5("scouting/multicast/enabled", "true" if cfg.multicast_scouting else "false")
    c.insert_json5("connect/exit_on_failure", "false")
    c.insert_json5("connect/timeout_ms", "{ router: -1, peer: -1, client: -1 }")
    c.insert_json5("connect/retry", "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }")
    c.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    verifier = None
    if cfg.tls:
        d = cfg.tls
        own = actor_certificate(d, ident, cfg.eval)

        def need(name):
            p = os.path.join(d, name)
            if not os.path.isfile(p):
                raise ValueError(f"--tls {d}: {name} is missing (make credentials with `learner certs --out {d}`)")
            return json.dumps(os.path.abspath(p))

        tls = (
            f"{{ root_ca_certificate: {need('ca.pem')}, connect_certificate: {need(own + '.pem')}, "
            f"connect_private_key: {need(own + '.key')}, enable_mtls: true, verify_name_on_connect: true, close_link_on_expiration: true }}"
        )
        c.insert_json5("transport/link/tls", tls)
        c.insert_json5("transport/link/protocols", '["tls"]')
        bad = [e for e in cfg.connect + cfg.listen if not e.startswith("tls/")]
        if bad:
            raise ValueError(f"--tls: endpoint {bad[0]!r} is not tls/...; with --tls every endpoint must be TLS")
        pub = os.path.join(d, VERIFYING_KEY_FILE)
        if os.path.isfile(pub):
            with open(pub) as f:
                verifier = Verifier(f.read(), cfg.run)
        else:
            log.warning("--tls %s has no %s: the learner's policy, control and info are not checked for its signature", d, VERIFYING_KEY_FILE)
    return c, verifier


def actor_certificate(d, ident, eval_):
    """Which certificate of `d` the actor presents: its own (`actor-<id>`,
    `evaluator-<id>`), else the shared `actor` one (never for an evaluator)."""
    has = lambda cn: os.path.isfile(os.path.join(d, cn + ".pem"))
    own = ("evaluator-" if eval_ else "actor-") + ident
    if has(own):
        return own
    if not eval_ and has("actor"):
        return "actor"
    role = "--evaluator-id" if eval_ else "--actor-id"
    raise ValueError(f"--tls {d}: no certificate for {'evaluator' if eval_ else 'actor'} id {ident!r}: make one with `learner certs --out {d} --reuse-ca {role} {ident}` and start with --id {ident}")


class Actor:
    """The acting half: policy copy, transition accumulation, sequence numbers."""

    def __init__(self, ident, spec, n, seed):
        self.id = ident
        self.incarnation = now_us()
        self.spec = spec
        self.n = n
        self.low = np.asarray(spec.act_low, dtype=np.float32)
        self.high = np.asarray(spec.act_high, dtype=np.float32)
        self.policy = None
        self.applied = (0, 0)  # (epoch, version) of the applied weights
        self.rng = np.random.default_rng(seed ^ 0xAC705EED)
        self.seq = 0
        self.obs = None
        self.episode_step = np.zeros(n, dtype=np.uint32)
        self.random = True
        self.unstable = 0
        self.out_of_bounds = 0
        # The ingest gate's bounds (the spec's, else the learner's default --max-abs-value).
        self.obs_limit = min(spec.obs_bound or DEFAULT_MAX_ABS, DEFAULT_MAX_ABS)
        self.reward_limit = min(spec.reward_bound or DEFAULT_MAX_ABS, DEFAULT_MAX_ABS)
        self._clear()

    def _clear(self):
        self.p_obs, self.p_act, self.p_rew, self.p_next, self.p_term, self.p_trunc, self.p_env, self.p_step = ([] for _ in range(8))
        self.pending = 0
        self.pending_version = 0

    def wants(self, w, epoch):
        return w.epoch == epoch and (w.epoch != self.applied[0] or w.version > self.applied[1])

    def update(self, w, epoch, refused):
        """Applies weights `w` if they pass the gate: the learner's epoch,
        newer, a well-formed finite policy for the run's env."""
        if not self.wants(w, epoch):
            return False
        try:
            p = Policy.from_bytes(w.safetensors)
            p.check_env(self.spec)
        except Exception as e:  # from_bytes turns a malformed file into ValueError; nothing from the network may stop the actor
            refused.count("policy/bad_file", "policy", str(e)[:300])
            return False
        self.policy = p
        self.applied = (w.epoch, w.version)
        return True

    def select_action(self, warmup, deterministic):
        """(actions in [-1, 1], actions in the env's bounds)."""
        self.random = True
        if self.policy is not None and not warmup:
            eps = None if deterministic else self.rng.standard_normal((self.n, self.spec.act_dim)).astype(np.float32)
            unit = self.policy.act_unit(self.obs, eps)
            if np.all(np.isfinite(unit)):
                self.random = False
                return unit, self.scale(unit)
        unit = self.rng.uniform(-1.0, 1.0, (self.n, self.spec.act_dim)).astype(np.float32)
        return unit, self.scale(unit)

    def scale(self, unit):
        return self.low + (unit + np.float32(1)) * np.float32(0.5) * (self.high - self.low)

    def observe_first(self, obs):
        self.obs = np.asarray(obs, dtype=np.float32).reshape(self.n, -1)

    def observe(self, unit, next_obs, rewards, terminated, truncated, final_obs, batch_len):
        """Records one vector step; returns an encoded batch when `batch_len` are pending."""
        if self.pending == 0:
            self.pending_version = 0 if self.random else self.applied[1]
        ended = terminated | truncated
        for i in range(self.n):
            nxt = final_obs[i] if ended[i] else next_obs[i]
            if not (np.isfinite(rewards[i]) and np.all(np.isfinite(self.obs[i])) and np.all(np.isfinite(nxt))):
                self.unstable += 1  # the learner would refuse the whole batch
                continue
            if abs(rewards[i]) > self.reward_limit or np.max(np.abs(self.obs[i])) > self.obs_limit or np.max(np.abs(nxt)) > self.obs_limit:
                self.out_of_bounds += 1  # beyond the spec's bounds: the learner would refuse the whole batch
                continue
            self.p_obs.append(self.obs[i])
            self.p_act.append(unit[i])
            self.p_rew.append(rewards[i])
            self.p_next.append(final_obs[i] if ended[i] else next_obs[i])
            self.p_term.append(bool(terminated[i]))
            self.p_trunc.append(bool(truncated[i]) and not bool(terminated[i]))
            self.p_env.append(i)
            self.p_step.append(int(self.episode_step[i]))
        self.episode_step = np.where(ended, 0, self.episode_step + 1).astype(np.uint32)
        self.pending = len(self.p_rew)
        self.observe_first(next_obs)
        if self.pending < batch_len or self.pending == 0:
            return None
        b = TransitionBatch(
            actor_id=self.id,
            seq=self.seq,
            incarnation=self.incarnation,
            policy_version=self.pending_version,
            obs=np.asarray(self.p_obs, dtype=np.float32).reshape(-1),
            actions=np.asarray(self.p_act, dtype=np.float32).reshape(-1),
            rewards=np.asarray(self.p_rew, dtype=np.float32),
            next_obs=np.asarray(self.p_next, dtype=np.float32).reshape(-1),
            terminated=np.asarray(self.p_term, dtype=bool),
            truncated=np.asarray(self.p_trunc, dtype=bool),
            env_index=np.asarray(self.p_env, dtype=np.uint16),
            episode_step=np.asarray(self.p_step, dtype=np.uint32),
        )
        self.seq += 1
        self._clear()
        return codec.encode(b)


def batch_len(batch_size, window):
    """`--batch-size`, or the learner's advised window where that is smaller."""
    b = max(1, batch_size)
    return b if window == 0 else min(b, window)


class Link:
    """The zenoh session and what the learner says through it (its liveliness,
    info, control and weights), shared between zenoh's threads and the env loop."""

    def __init__(self, cfg, keys, ident, verifier):
        import zenoh

        self.zenoh = zenoh
        self.cfg, self.keys, self.id, self.verifier = cfg, keys, ident, verifier
        self.refused = Refusals()
        self.lock = threading.Condition()
        self.learner_alive = False
        self.epoch = 0
        self.control = None
        self.newest_control = (0, 0, 0)
        self.acked = (0, 0)  # (incarnation, next_seq) of this actor
        self.weights = None  # newest PolicyWeights received, not yet applied
        self.other_epoch = 0
        self.relearn = threading.Event()
        self.session = None
        self.heard = time.monotonic()  # when the learner last said something this actor accepted
        self.weights_applied = 0  # the env loop's count (the refetch looks at it)
        self.send_failures = 0
        self.links = 0  # sessions opened so far
        self.zconf = None
        self.hello = None  # the Hello this actor said, said again on every new session

    def open_body(self, payload):
        if self.verifier is None:
            return body_of(payload)
        return self.verifier.open(payload)

    def decode(self, payload, what):
        try:
            return codec.decode(self.open_body(payload))
        except (codec.DecodeError, SignError) as e:
            self.refused.count(e.code, what, str(e))
            return None

    def connect(self, zconf, stop):
        """Opens the session (a client's open waits until it reaches its
        endpoint: on a thread of its own, so a stop is heard meanwhile);
        False if stopped first."""
        opened = {}

        def open_():
            try:
                opened["session"] = self.zenoh.open(zconf)
            except Exception as e:  # zenoh's errors: a bad config, a TLS file it cannot read
                opened["error"] = e

        t = threading.Thread(target=open_, name="zenoh-open", daemon=True)
        t.start()
        waited = time.monotonic()
        while t.is_alive():
            if stop.wait(0.2):
                return False
            if time.monotonic() - waited > 10:
                log.info("still connecting to the learner's endpoint")
                waited = time.monotonic()
        if "error" in opened:
            raise RuntimeError(f"zenoh open: {opened['error']}")
        self.zconf = zconf
        s, k = opened["session"], self.keys
        self.links += 1
        link = self.links
        # A session's callbacks speak for it only while it is the current one
        # (a closing session's liveliness can still say "gone").
        token = s.liveliness().declare_token(k.alive(self.id))
        subs = [
            s.liveliness().declare_subscriber(k.alive(LEARNER_ALIVE_ID), lambda sample: self.on_learner(sample, link), history=True),
            s.declare_subscriber(k.policy(), lambda sample: self.offer(sample.payload.to_bytes())),
            s.declare_subscriber(k.control(), lambda sample: self.on_control(sample.payload.to_bytes())),
        ]
        tx = s.declare_publisher(k.transitions(self.id), congestion_control=self.zenoh.CongestionControl.BLOCK)
        episodes = s.declare_publisher(k.evaluations(self.id) if self.cfg.eval else k.episodes(self.id))
        self.session, self.token, self.subs, self.tx, self.episodes = s, token, subs, tx, episodes
        return True

    def relink(self, stop):
        """Closes the session (bounded: a half-dead transport must not hold
        the actor) and opens a new one with a new zenoh id, then says hello
        again; the learner is away meanwhile (batches wait in the outbox).
        Retries every second until it is open or `stop` is set."""
        old = self.session
        with self.lock:
            self.learner_alive = False
        closer = threading.Thread(target=_close_quietly, args=(old,), name="zenoh-close", daemon=True)
        closer.start()
        closer.join(2.0)
        while not stop.is_set():
            try:
                if not self.connect(self.zconf, stop):
                    return
                break
            except RuntimeError as e:
                log.warning("opening a new zenoh session failed: %s; trying again", e)
                stop.wait(1.0)
        with self.lock:
            self.heard = time.monotonic()
        if self.hello is not None:
            self.put(self.episodes, self.hello)
        log.info("new zenoh session (%d so far): waiting for the learner", self.links)

    def on_learner(self, sample, link):
        if link != self.links:
            return
        up = sample.kind == self.zenoh.SampleKind.PUT
        with self.lock:
            self.learner_alive = up
            if up:
                self.heard = time.monotonic()
            self.lock.notify_all()
        log.info("learner liveliness: %s", "up" if up else "gone")
        if up:
            self.relearn.set()

    def offer(self, payload):
        m = self.decode(payload, "policy")
        if m is None:
            return
        if not isinstance(m, PolicyWeights):
            self.refused.count("invalid/kind", "policy", f"unexpected {codec.kind(m)} message on this key (expected policy)")
            return
        if m.version == 0:
            self.refused.count("invalid/policy_version", "policy", "policy version must be at least 1")
            return
        with self.lock:
            if self.epoch == 0:
                return  # before the first info reply: no epoch to hold it to yet (the weights are fetched after it)
            if m.epoch != self.epoch:
                self.refused.count("epoch/other", "policy", f"weights of epoch {m.epoch}, the learner's is {self.epoch}")
                return
            if self.weights is None or m.version > self.weights.version:
                self.weights = m
                self.lock.notify_all()

    def on_control(self, payload):
        c = self.decode(payload, "control")
        if c is None:
            return
        if not isinstance(c, Control):
            self.refused.count("invalid/kind", "control", f"unexpected {codec.kind(c)} message on this key (expected control)")
            return
        with self.lock:
            if self.epoch == 0:
                # Before the first info reply (the Rust actor subscribes to
                # control only after it): not a refusal, nothing to hold it to yet.
                return
            if c.epoch != self.epoch:
                self.refused.count("epoch/other", "control", f"control of epoch {c.epoch}, the learner's is {self.epoch}")
                self.other_epoch += 1
                if self.other_epoch >= 10:  # the learner restarted and its token's return was missed
                    self.other_epoch = 0
                    self.relearn.set()
                return
            this = (c.epoch, c.updates, c.inserted)
            if self.verifier is not None and this[0] == self.newest_control[0] and (this[1] < self.newest_control[1] or this[2] < self.newest_control[2]):
                self.refused.count("sig/replayed", "control", "older than the newest control")
                return
            self.newest_control = this
            self.other_epoch = 0
            self.heard = time.monotonic()
            for a in c.acks:
                if a.actor_id == self.id:
                    self.acked = (a.incarnation, a.next_seq)
            c.acks = []
            self.control = c
            if not self.learner_alive:
                # After a partition a client may get its subscriptions back without the token being replayed.
                self.learner_alive = True
                self.relearn.set()
            self.lock.notify_all()

    def query_info(self):
        """The learner's `RunInfo` for this run, or None (nobody answered)."""
        z = self.zenoh
        chosen = None
        try:
            replies = self.session.get(self.keys.info(self.id), target=z.QueryTarget.ALL, consolidation=z.ConsolidationMode.NONE, timeout=2.0)
        except z.ZError as e:
            log.debug("info query: %s", e)
            return None
        for reply in replies:
            sample = reply.ok
            if sample is None:
                continue
            i = self.decode(sample.payload.to_bytes(), "info")
            if i is None:
                continue
            if not isinstance(i, RunInfo):
                self.refused.count("invalid/kind", "info", f"unexpected {codec.kind(i)} message on this key (expected run_info)")
                continue
            why = check_run_info(i, self.keys.run)
            if why is not None:
                self.refused.count(why[0], "info", why[1])
                continue
            if chosen is None:
                chosen = i
            elif chosen != i:
                self.refused.count("info/conflicting", "info", "two different valid info replies: is another process answering? (use --tls)")
        if chosen is not None:
            with self.lock:
                if self.verifier is not None and self.epoch != 0 and chosen.epoch < self.epoch:
                    self.refused.count("sig/replayed", "info", f"epoch {chosen.epoch} is older than {self.epoch}")
                    return None
                if self.epoch not in (0, chosen.epoch):
                    log.info("learner epoch changed (restarted learner): %d -> %d", self.epoch, chosen.epoch)
                    self.weights = None
                self.epoch = chosen.epoch
                self.heard = time.monotonic()
                self.lock.notify_all()
        return chosen

    def put(self, publisher, payload):
        """Sends; a failed put is counted (the session may be closing), never the actor's end."""
        try:
            publisher.put(payload)
            return True
        except Exception as e:  # zenoh.ZError on a closed or broken session
            self.send_failures += 1
            if self.send_failures == 1:
                log.warning("a put failed: %s", e)
            return False

    def start_relearner(self, stop, spec_id):
        """A thread that learns the learner's epoch again whenever asked
        (its liveliness token back, controls of another epoch), retrying
        every 200 ms while the learner is there until `info` answers, then
        fetches its latest weights; past the warm-up without any weights it
        asks `policy/latest` every 5 s; after `relink_after_s` without a word
        from the learner (SILENCE where that is 0) it takes it as away
        (batches wait in the outbox) and, unless it is 0, closes the zenoh
        session and opens a new one (`Link.relink`)."""
        relink_after = self.cfg.relink_after_s
        away_after = relink_after if relink_after > 0 else SILENCE

        def loop():
            last_fetch = time.monotonic()
            while not stop.is_set():
                if self.relearn.wait(0.2):
                    self.relearn.clear()
                    while not stop.is_set() and self.learner_alive:
                        i = self.query_info()
                        if i is not None:
                            if i.spec.id != spec_id:
                                log.error("the learner now runs %s, this actor steps %s: its weights will be refused", i.spec.id, spec_id)
                            self.fetch_latest()
                            break
                        stop.wait(0.2)
                now = time.monotonic()
                with self.lock:
                    warm = self.control is None or self.control.warmup
                    silent = now - self.heard
                    if self.learner_alive and silent > away_after:
                        self.learner_alive = False
                        log.warning("no word from the learner for %.0f s: taken as away until it is heard again", silent)
                if relink_after > 0 and silent > relink_after:
                    log.warning("no word from the learner for %.0f s: closing this zenoh session and opening a new one", silent)
                    self.relink(stop)
                    continue
                if not warm and self.weights_applied == 0 and now - last_fetch > REFETCH_EVERY:
                    last_fetch = now
                    self.fetch_latest()

        t = threading.Thread(target=loop, name="relearner", daemon=True)
        t.start()
        return t

    def fetch_latest(self):
        z = self.zenoh
        try:
            replies = self.session.get(self.keys.policy_latest(self.id), target=z.QueryTarget.ALL, consolidation=z.ConsolidationMode.NONE, timeout=10.0)
        except z.ZError:
            return
        for reply in replies:
            if reply.ok is not None:
                self.offer(reply.ok.payload.to_bytes())

    def close(self):
        _close_quietly(self.session)


def _close_quietly(session):
    if session is not None:
        try:
            session.close()
        except Exception:  # closing a half-dead session must not hold the actor
            pass


def check_run_info(i, run):
    """(code, detail) if a run info must be refused, else None: the Rust
    `validate_run_info` (a built-in id's spec is the table's row, which this
    actor's env check compares against gymnasium's) and this run's."""
    try:
        Keys(i.run)
    except ValueError as e:
        return ("invalid/name", str(e))
    s = i.spec
    ok = (
        0 < len(s.id) <= 128
        and all(c.isascii() and (c.isalnum() or c in "-_.:/") for c in s.id)
        and 1 <= s.obs_dim <= 65_536
        and 1 <= s.act_dim <= 4_096
        and len(s.act_low) == s.act_dim == len(s.act_high)
        and all(np.isfinite(l) and np.isfinite(h) and l < h and h - l <= 1e6 for l, h in zip(s.act_low, s.act_high))
        and s.max_episode_steps >= 1
        and (s.max_reward is None or np.isfinite(s.max_reward))
        and all(b is None or (np.isfinite(b) and b > 0) for b in (s.obs_bound, s.reward_bound))
    )
    if not ok:
        return ("invalid/spec", f"run info's env spec for {s.id[:32]} is not a valid env spec")
    if not i.hidden or len(i.hidden) > 16 or any(h == 0 or h > 65_536 for h in i.hidden):
        return ("invalid/name", "run info's hidden widths are out of range")
    if i.run != run:
        return ("info/other_run", f"info of run {i.run[:32]!r}")
    return None


class Stats:
    def __init__(self):
        self.env_steps = 0
        self.batches_sent = 0
        self.batches_dropped = 0
        self.episodes = 0
        self.last_episode_return = None
        self.recent_returns = deque(maxlen=20)
        self.weights_applied = 0
        self.flow_waits = 0
        self.ack_timeouts = 0


def run(cfg, stop=None):
    """Runs the actor until `stop` (a `threading.Event`) is set, `--max-steps`
    or `--max-episodes` are reached, or an error. Returns its `Stats`."""
    stop = stop or threading.Event()
    if cfg.envs < 1 or cfg.batch_size < 1 or cfg.max_unacked < 1:
        raise ValueError("--envs, --batch-size and --max-unacked must be at least 1")
    if cfg.eval and cfg.envs != 1:
        raise ValueError("--eval: an evaluator steps one env (--envs 1)")
    r = cfg.relink_after_s
    if not (math.isfinite(r) and (r == 0 or 1 <= r <= 86_400)):
        raise ValueError(f"--relink-after-s must be 0 (off) or between 1 and 86400 seconds, got {r}")
    ident = cfg.id or default_id()
    check_id("actor id", ident, extra=".")
    if ident == LEARNER_ALIVE_ID:
        raise ValueError('actor id "learner" is reserved (the learner\'s liveliness token)')
    keys = Keys(cfg.run)
    zconf, verifier = zenoh_config(cfg, ident)
    link = Link(cfg, keys, ident, verifier)
    log.info("connecting to %s (run %s, actor %s)", ", ".join(cfg.connect) or "zenoh's defaults", cfg.run, ident)
    if not link.connect(zconf, stop):
        return Stats()
    try:
        return _run(cfg, link, keys, ident, stop)
    finally:
        link.close()


def _wait_for_info(link, stop, run):
    waited, note = time.monotonic(), 0.0
    while not stop.is_set():
        i = link.query_info()
        if i is not None:
            return i
        if time.monotonic() - waited >= note:
            log.info("waiting for the learner of run %s", run)
            note = note + 10.0 if note else 10.0
        stop.wait(0.5)
    return None


def _run(cfg, link, keys, ident, stop):
    stats = Stats()
    info = _wait_for_info(link, stop, cfg.run)
    if info is None:
        return stats
    if info.lockstep is not None and not cfg.eval:
        raise RuntimeError(f"run {info.run} is a lockstep run (learner --lockstep): its actors must act bit for bit as `learner train`, which only the Rust actor does")
    spec = info.spec
    venv, env_id, limit = envs_mod.make(cfg.env, 1 if cfg.eval else cfg.envs, cfg.vector, max_episode_steps=spec.max_episode_steps)
    try:
        envs_mod.check(spec, envs_mod.spec_of(venv, env_id, limit))
        return _loop(cfg, link, keys, ident, stop, stats, info, venv)
    finally:
        venv.close()


def _loop(cfg, link, keys, ident, stop, stats, info, venv):
    spec = info.spec
    n = venv.num_envs
    seed = cfg.seed if cfg.seed is not None else (info.seed ^ fnv1a(ident))
    seed &= 0xFFFFFFFFFFFFFFFF
    link.hello = codec.encode(Hello(ident, n, cfg.eval))
    link.put(link.episodes, link.hello)
    link.fetch_latest()
    link.start_relearner(stop, spec.id)
    log.info("joined run %s: env %s, %d envs, seed %d, epoch %d%s", info.run, spec.id, n, seed, info.epoch, " (evaluator)" if cfg.eval else "")
    actor = Actor(ident, spec, n, seed)
    obs, _ = venv.reset(seed=seed)  # env i resets first with seed + i
    actor.observe_first(obs)
    returns = np.zeros(n)
    outbox = deque()
    ack_floor = (0, 0)  # (epoch, batches made then): batches of an earlier learner are not this one's to acknowledge
    last_ack, blocked_since = 0, None
    evaluated = (0, 0)
    started = last_log = last_status = time.monotonic()
    while not stop.is_set():
        with link.lock:
            w, link.weights = link.weights, None
            c, alive, epoch, acked = link.control, link.learner_alive, link.epoch, link.acked
        if w is not None and actor.update(w, epoch, link.refused):
            stats.weights_applied += 1
            link.weights_applied = stats.weights_applied
        now = time.monotonic()
        if cfg.status and now - last_status >= 1.0:
            last_status = now
            write_status(cfg.status, ident, actor, stats, link)
        if now - last_log >= cfg.log_every:
            last_log = now
            log.info("env steps %d (%.0f/s), batches sent %d, policy version %d, episodes %d, last return %s",
                     stats.env_steps, stats.env_steps / max(now - started, 1e-9), stats.batches_sent, actor.applied[1], stats.episodes, stats.last_episode_return)
        if (cfg.max_steps is not None and stats.env_steps >= cfg.max_steps) or (cfg.max_episodes is not None and stats.episodes >= cfg.max_episodes):
            break
        # Send what waits while the learner is there.
        while alive and outbox:
            if not link.put(link.tx, outbox[0]):
                break
            outbox.popleft()
            stats.batches_sent += 1
        if c is None:  # the learner's first control (its warm-up, its window) is not in yet
            wait(link, 0.1)
            continue
        if cfg.eval:
            if actor.applied == evaluated or c.warmup or actor.policy is None:
                wait(link, 0.1)
                continue
        elif c.paused:
            wait(link, 0.1)
            continue
        else:
            # Flow control: at most the window beyond the acknowledgement.
            made = actor.seq
            ack = acked[1] if acked[0] == actor.incarnation else 0
            if ack_floor[0] != c.epoch:
                ack_floor = (c.epoch, made)
            if ack != last_ack:
                last_ack, blocked_since = ack, None
            bl = batch_len(cfg.batch_size, c.window)
            window = min(max(c.window // bl, 1), cfg.max_unacked) if c.window > 0 else cfg.max_unacked
            full = made - max(ack, ack_floor[1]) >= window
            if not full:
                blocked_since = None
            elif alive:
                blocked_since = blocked_since or time.monotonic()
                if time.monotonic() - blocked_since > ACK_TIMEOUT:
                    stats.ack_timeouts += 1
                    ack_floor, blocked_since = (ack_floor[0], made), None
            if full and ack_floor[1] != made:
                stats.flow_waits += 1
                wait(link, 0.1)
                continue
        unit, scaled = actor.select_action(c.warmup and not cfg.eval, cfg.eval)
        next_obs, rewards, terminated, truncated, infos = venv.step(scaled)
        stats.env_steps += n
        rewards = np.asarray(rewards, dtype=np.float64)
        terminated, truncated = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
        ended = terminated | truncated
        returns += rewards
        final_obs = next_obs
        if ended.any():
            final_obs = np.array(next_obs, dtype=np.float32).reshape(n, -1)
            fo = infos.get("final_obs")
            for i in np.flatnonzero(ended):
                final_obs[i] = np.asarray(fo[i], dtype=np.float32).reshape(-1)
            for i in np.flatnonzero(ended):
                length = int(actor.episode_step[i]) + 1
                stats.episodes += 1
                stats.last_episode_return = float(returns[i])
                stats.recent_returns.append(float(returns[i]))
                link.put(link.episodes, codec.encode(EpisodeResult(ident, float(returns[i]), length, cfg.eval, actor.applied[1])))
                returns[i] = 0.0
            if cfg.eval:
                evaluated = actor.applied
        if cfg.eval:
            actor.episode_step = np.where(ended, 0, actor.episode_step + 1).astype(np.uint32)
            actor.observe_first(next_obs)
            continue
        b = actor.observe(unit, np.asarray(next_obs, dtype=np.float32).reshape(n, -1), rewards.astype(np.float32), terminated, truncated,
                          np.asarray(final_obs, dtype=np.float32).reshape(n, -1), batch_len(cfg.batch_size, c.window))
        if b is not None:
            if alive and not outbox and link.put(link.tx, b):
                stats.batches_sent += 1
            else:
                outbox.append(b)
                while len(outbox) > cfg.max_unacked:
                    outbox.popleft()
                    stats.batches_dropped += 1
    if cfg.status:
        write_status(cfg.status, ident, actor, stats, link)
    return stats


def wait(link, seconds):
    with link.lock:
        link.lock.wait(seconds)


def write_status(path, ident, actor, stats, link):
    s = {
        "actor_id": ident,
        "env_steps": stats.env_steps,
        "batches_sent": stats.batches_sent,
        "batches_dropped": stats.batches_dropped,
        "episodes": stats.episodes,
        "last_episode_return": stats.last_episode_return,
        "recent_returns": list(stats.recent_returns),
        "policy_version": actor.applied[1],
        "weights_applied": stats.weights_applied,
        "flow_waits": stats.flow_waits,
        "ack_timeouts": stats.ack_timeouts,
        "learner_epoch": link.epoch,
        "learner_alive": link.learner_alive,
        "unstable_steps": actor.unstable,
        "out_of_bounds_steps": actor.out_of_bounds,
        "send_failures": link.send_failures,
        "links": link.links,
        "refused": dict(link.refused.counts),
    }
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        with open(tmp, "w") as f:
            json.dump(s, f)
        os.replace(tmp, path)
    except OSError as e:  # a status file is for watching the actor, never a reason to stop it
        log.warning("--status %s: %s", path, e)
