//! The replay buffer: fixed capacity, a ring, f32 struct-of-arrays, sampled
//! from a seeded RNG, uniformly or by episode return ([`Sampler`]). Its
//! memory (capacity x transition size) is checked against the machine's
//! available memory up front.
//!
//! # Return-prioritised replay
//! Banerjee, Chen and Noman, "Improved Soft Actor-Critic: Mixing
//! Prioritized Off-Policy Samples with On-Policy Experiences" (IEEE TNNLS
//! 2022, arXiv 2109.11767) favour transitions from high-return episodes and
//! put the newest experience in every minibatch. The paper's own equations
//! were not available to us; this follows the first author's released code
//! (`cbanerji/Sample_efficient_RL.`, `sac_isac/sac_isac.py`), step for step:
//!
//! 1. Every stored transition carries `R(e)`, the undiscounted return of
//!    the whole episode `e` it came from; it is known once `e` ends
//!    ([`ReplayBuffer::end_episode`]; in the distributed learner every env
//!    of every actor is its own stream, [`ReplayBuffer::push_from`] and
//!    [`ReplayBuffer::end_stream`]). Transitions of a running episode are
//!    not candidates (the authors add an episode to the buffer only when it
//!    has ended).
//! 2. Draw `2B` candidates uniformly, without replacement, from the
//!    transitions whose episode has ended.
//! 3. Let `p` be the returns of the first `B` candidates and `q` those of
//!    the other `B`; their cosine similarity is
//!    `sim = (p . q) / (|p| |q|)` (1 when a norm is 0).
//! 4. If `sim < threshold` (the authors' 0.5), the minibatch is the `B`
//!    candidates with the highest `R(e)` (ties in draw order); otherwise it
//!    is the first `B` candidates, a uniform draw.
//! 5. On-policy mixing: the first `recent` rows of the minibatch are
//!    replaced by the `recent` newest transitions, running episode
//!    included (the authors: 1, the transition just observed).
//!
//! Until any episode has ended there is no candidate, and the minibatch is
//! drawn uniformly from everything; with fewer than `2B` candidates they
//! are drawn with replacement. With returns of one sign the similarity is
//! usually above 0.5, so most minibatches are uniform draws: the share of
//! ranked minibatches is counted ([`ReplayBuffer::prioritized_share`]) and
//! logged as `charts/prioritized_share`.
use std::collections::BTreeMap;

use rand::Rng;

/// Replay buffer errors.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "replay buffer of {capacity} transitions x {bytes_per} bytes = {need_gib:.2} GiB does not fit: \
         {avail_gib:.2} GiB of memory available; lower --buffer-size"
    )]
    TooLarge { capacity: usize, bytes_per: usize, need_gib: f64, avail_gib: f64 },
    #[error("capacity must be at least 1")]
    ZeroCapacity,
    #[error("transition has {what} of length {got}, expected {expected}")]
    Shape { what: &'static str, got: usize, expected: usize },
    #[error("transition holds a non-finite {0}")]
    NotFinite(&'static str),
    #[error("replay buffer holds {0}")]
    Invalid(&'static str),
    #[error("return-prioritised replay: {0}")]
    Sampler(String),
    #[error("n-step windows: {0}")]
    NStep(String),
}

/// How minibatches are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub enum Sampler {
    /// Uniformly, with replacement (SAC's).
    #[default]
    Uniform,
    /// Banerjee et al.'s return-prioritised draw with on-policy mixing (module doc).
    ReturnPrioritized(ReturnPriority),
}

/// The return-prioritised sampler's parameters (defaults: the authors' code).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReturnPriority {
    /// Cosine similarity of the two halves' returns below which the
    /// candidates are ranked by return (the authors' "SDP threshold": 0.5).
    pub threshold: f64,
    /// Newest transitions put in every minibatch (the authors': 1).
    pub recent: usize,
}

impl Default for ReturnPriority {
    fn default() -> Self {
        ReturnPriority { threshold: 0.5, recent: 1 }
    }
}

impl ReturnPriority {
    /// Checks the parameters against a minibatch size.
    pub fn check(&self, batch_size: usize) -> Result<(), ReplayError> {
        if !(self.threshold.is_finite() && (-1.0..=1.0).contains(&self.threshold)) {
            return Err(ReplayError::Sampler(format!("the similarity threshold must be in [-1, 1], not {}", self.threshold)));
        }
        if self.recent > batch_size {
            return Err(ReplayError::Sampler(format!("{} recent transitions do not fit a minibatch of {batch_size}", self.recent)));
        }
        Ok(())
    }
}

/// The episode returns behind [`Sampler::ReturnPrioritized`].
#[derive(Debug, Clone)]
struct Returns {
    cfg: ReturnPriority,
    /// `R(e)` of each slot's episode; NaN while that episode runs.
    of_slot: Vec<f32>,
    /// Slots with a known return.
    known: usize,
    /// The running episodes, by stream (an env of an actor; `learner
    /// train`'s one env is stream 0).
    open: BTreeMap<u64, OpenEpisode>,
    /// Minibatches drawn, and how many of them were ranked by return.
    batches: u64,
    ranked: u64,
}

/// A running episode: the insertions that hold its transitions, the sum
/// of their rewards, and the step its next transition should carry.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OpenEpisode {
    pub inserts: Vec<u64>,
    pub sum: f64,
    #[serde(default)]
    pub next_step: Option<u32>,
}

/// The most running episodes followed at once (streams beyond it are a
/// peer inventing them; the oldest half is then forgotten).
pub const MAX_OPEN_EPISODES: usize = 16_384;

/// What a checkpoint holds of the return-prioritised sampler besides the
/// per-slot returns: the running episodes and the minibatch counters.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReturnMeta {
    pub open: BTreeMap<u64, OpenEpisode>,
    pub batches: u64,
    pub ranked: u64,
}

/// One sampled minibatch, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub size: usize,
    /// `[size, obs_dim]`
    pub obs: Vec<f32>,
    /// `[size, act_dim]`, in the policy's [-1, 1] space.
    pub actions: Vec<f32>,
    /// `[size]`
    pub rewards: Vec<f32>,
    /// `[size, obs_dim]`
    pub next_obs: Vec<f32>,
    /// `[size]`, 1.0 where the episode terminated (no bootstrap), else 0.0.
    /// A time-limit truncation is 0.0: it bootstraps.
    pub terminated: Vec<f32>,
    /// `[size]`: what each row's bootstrap is discounted by (`gamma^m` of
    /// its n-step return, [`crate::nstep`]); empty: gamma (1-step returns).
    pub discount: Vec<f32>,
    /// The buffer slots the rows came from (empty for a hand-made batch).
    pub rows: Vec<usize>,
}

/// Equal when every field is, returns compared bit for bit (NaN, "episode
/// running", equals itself).
impl PartialEq for Returns {
    fn eq(&self, o: &Returns) -> bool {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        self.cfg == o.cfg
            && bits(&self.of_slot) == bits(&o.of_slot)
            && (self.known, &self.open, self.batches, self.ranked) == (o.known, &o.open, o.batches, o.ranked)
    }
}

impl Returns {
    /// Gives the insertions of `episode` (still in the ring) the return `ret`.
    /// (A return that is not finite leaves them unknown.) Insertion `k` is
    /// `inserted - k` slots behind `head` while `k >= inserted - len`.
    fn assign(&mut self, episode: &OpenEpisode, ret: f64, ring: (u64, u64, u64, u64)) {
        let (inserted, len, capacity, head) = ring;
        if !ret.is_finite() {
            return;
        }
        for &k in &episode.inserts {
            if k < inserted.saturating_sub(len) || k >= inserted {
                continue; // overwritten since
            }
            let slot = ((head + capacity - (inserted - k)) % capacity) as usize;
            if self.of_slot[slot].is_nan() {
                self.known += 1;
            }
            self.of_slot[slot] = ret as f32;
        }
    }

    /// Forgets running episodes whose every transition has been overwritten
    /// (an actor that went away mid-episode).
    fn prune(&mut self, inserted: u64, len: u64) {
        let oldest = inserted.saturating_sub(len);
        self.open.retain(|_, e| e.inserts.last().is_some_and(|&k| k >= oldest));
        if self.open.len() > MAX_OPEN_EPISODES {
            // More running episodes than any real run has (a peer making up
            // streams): keep the half most recently added to.
            let mut last: Vec<u64> = self.open.values().filter_map(|e| e.inserts.last().copied()).collect();
            last.sort_unstable();
            let cut = last[last.len() - MAX_OPEN_EPISODES / 2];
            self.open.retain(|_, e| e.inserts.last().is_some_and(|&k| k >= cut));
        }
    }

    /// Steps 2-5 of the module doc: `size` slots into `rows`.
    fn draw(&mut self, size: usize, len: usize, head: usize, capacity: usize, rng: &mut impl Rng, rows: &mut Vec<usize>) {
        self.batches += 1;
        if self.known == 0 {
            rows.extend((0..size).map(|_| rng.random_range(0..len)));
        } else {
            // Candidates: slots whose episode has ended, by rejection (the
            // running episodes are a small part of a full buffer).
            let want = 2 * size;
            let distinct = self.known >= want;
            let mut cand: Vec<usize> = Vec::with_capacity(want);
            let mut tries = 0usize;
            while cand.len() < want {
                let i = rng.random_range(0..len);
                if !self.of_slot[i].is_nan() && !(distinct && cand.contains(&i)) {
                    cand.push(i);
                }
                tries += 1;
                if tries > 64 * want {
                    // Under 1/64 of the buffer has a known return (a uniform
                    // run's buffer resumed): draw uniformly meanwhile.
                    cand.clear();
                    break;
                }
            }
            if cand.is_empty() {
                rows.extend((0..size).map(|_| rng.random_range(0..len)));
                return self.mix_newest(size, len, head, capacity, rows);
            }
            let (p, q) = cand.split_at(size);
            let ret = |i: &usize| self.of_slot[*i] as f64;
            let dot: f64 = p.iter().zip(q).map(|(a, b)| ret(a) * ret(b)).sum();
            let norm = |v: &[usize]| v.iter().map(|i| ret(i) * ret(i)).sum::<f64>().sqrt();
            let (np, nq) = (norm(p), norm(q));
            let sim = if np == 0.0 || nq == 0.0 { 1.0 } else { dot / (np * nq) };
            if sim < self.cfg.threshold {
                self.ranked += 1;
                // Stable: equal returns keep their draw order.
                cand.sort_by(|a, b| ret(b).total_cmp(&ret(a)));
            }
            rows.extend_from_slice(&cand[..size]);
        }
        self.mix_newest(size, len, head, capacity, rows);
    }

    /// On-policy mixing: the newest transitions in the first rows (the r-th
    /// newest is at head - 1 - r, mod capacity, full ring or not).
    fn mix_newest(&self, size: usize, len: usize, head: usize, capacity: usize, rows: &mut [usize]) {
        for (r, row) in rows.iter_mut().enumerate().take(self.cfg.recent.min(size).min(len)) {
            *row = (head + capacity - 1 - r) % capacity;
        }
    }
}

/// Memory available to this process, in bytes (Linux `MemAvailable`, or the cgroup limit if lower).
pub fn available_memory() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?.split_whitespace().nth(1)?.parse().ok()?;
    let mut avail = kb * 1024;
    if let Ok(s) = std::fs::read_to_string("/sys/fs/cgroup/memory.max") {
        if let Ok(limit) = s.trim().parse::<u64>() {
            avail = avail.min(limit);
        }
    }
    Some(avail)
}

/// The ring buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    /// Next slot to write.
    head: usize,
    len: usize,
    /// Transitions ever inserted.
    inserted: u64,
    /// Episode returns, for the return-prioritised sampler.
    returns: Option<Returns>,
    /// n-step returns (`--n-step`, n >= 2): the adder between the streams and the ring.
    nstep: Option<crate::nstep::NStep>,
    /// Per slot, what its bootstrap is discounted by (`gamma^m`); empty for 1-step returns.
    discount: Vec<f32>,
    /// What the adder let out, before it is stored.
    emitted: Vec<crate::nstep::NStepTransition>,
}

impl ReplayBuffer {
    /// Bytes one transition takes.
    pub fn bytes_per_transition(obs_dim: usize, act_dim: usize) -> usize {
        4 * (2 * obs_dim + act_dim + 2)
    }

    /// A buffer of `capacity` transitions; errors if it cannot fit in memory.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<ReplayBuffer, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        let bytes_per = Self::bytes_per_transition(obs_dim, act_dim);
        let need = capacity as u64 * bytes_per as u64;
        if let Some(avail) = available_memory() {
            // Leave room for the networks, the process and the OS.
            if need > avail.saturating_sub(512 << 20) {
                let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
                return Err(ReplayError::TooLarge { capacity, bytes_per, need_gib: gib(need), avail_gib: gib(avail) });
            }
        }
        // Pages are touched as the ring fills; reserve, don't zero everything up front.
        Ok(ReplayBuffer {
            capacity,
            obs_dim,
            act_dim,
            obs: Vec::with_capacity(capacity * obs_dim),
            actions: Vec::with_capacity(capacity * act_dim),
            rewards: Vec::with_capacity(capacity),
            next_obs: Vec::with_capacity(capacity * obs_dim),
            terminated: Vec::with_capacity(capacity),
            head: 0,
            len: 0,
            inserted: 0,
            returns: None,
            nstep: None,
            discount: vec![],
            emitted: vec![],
        })
    }

    /// The same buffer storing `n`-step transitions ([`crate::nstep`]) with
    /// discount `gamma`; `n = 1` is the plain buffer. n-step returns and the
    /// return-prioritised sampler do not combine (its episode bookkeeping
    /// follows single steps): refused.
    pub fn with_n_step(mut self, n: usize, gamma: f32) -> Result<ReplayBuffer, ReplayError> {
        if n == 0 || n > 1000 {
            return Err(ReplayError::Invalid("--n-step must be 1 to 1000"));
        }
        if n > 1 && self.returns.is_some() {
            return Err(ReplayError::Invalid("--n-step above 1 does not combine with --replay return-prioritized"));
        }
        if !(gamma.is_finite() && (0.0..=1.0).contains(&gamma)) {
            return Err(ReplayError::Invalid("the discount must be in [0, 1]"));
        }
        self.nstep = (n > 1).then(|| crate::nstep::NStep::new(n, gamma));
        self.discount = if n > 1 { vec![gamma; self.len] } else { vec![] };
        Ok(self)
    }

    /// n of the n-step returns (1: SAC's own target).
    pub fn n_step(&self) -> usize {
        self.nstep.as_ref().map_or(1, |a| a.n())
    }

    /// The same buffer drawing minibatches with `sampler`.
    pub fn with_sampler(mut self, sampler: Sampler) -> ReplayBuffer {
        self.returns = match sampler {
            Sampler::Uniform => None,
            Sampler::ReturnPrioritized(cfg) => Some(Returns {
                cfg,
                of_slot: Vec::with_capacity(self.capacity),
                known: 0,
                open: BTreeMap::new(),
                batches: 0,
                ranked: 0,
            }),
        };
        if let Some(r) = &mut self.returns {
            r.of_slot.resize(self.len, f32::NAN);
        }
        self
    }

    /// How minibatches are drawn.
    pub fn sampler(&self) -> Sampler {
        self.returns.as_ref().map_or(Sampler::Uniform, |r| Sampler::ReturnPrioritized(r.cfg))
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Transitions ever inserted (including overwritten ones).
    pub fn inserted(&self) -> u64 {
        self.inserted
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Validates one transition: sizes and finiteness.
    pub fn check(&self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32]) -> Result<(), ReplayError> {
        let shape = |what, got: usize, expected| if got != expected { Err(ReplayError::Shape { what, got, expected }) } else { Ok(()) };
        shape("obs", obs.len(), self.obs_dim)?;
        shape("next_obs", next_obs.len(), self.obs_dim)?;
        shape("action", action.len(), self.act_dim)?;
        if !obs.iter().all(|x| x.is_finite()) {
            return Err(ReplayError::NotFinite("obs"));
        }
        if !next_obs.iter().all(|x| x.is_finite()) {
            return Err(ReplayError::NotFinite("next_obs"));
        }
        if !action.iter().all(|x| x.is_finite()) {
            return Err(ReplayError::NotFinite("action"));
        }
        if !reward.is_finite() {
            return Err(ReplayError::NotFinite("reward"));
        }
        Ok(())
    }

    /// Inserts one transition (overwriting the oldest when full). Nothing is
    /// written when it fails validation. For the return-prioritised sampler
    /// it belongs to the running episode of stream 0 (`learner train`'s env).
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool) -> Result<(), ReplayError> {
        self.push_from(0, None, obs, action, reward, next_obs, terminated)
    }

    /// Inserts a batch of an actor's transitions in order (the distributed
    /// learner's, and `learner train --envs K`'s, one rule): transition `k`
    /// belongs to stream `stream_of(env_index[k])` at its `episode_step`,
    /// and a terminated or truncated one ends its stream's episode. Returns
    /// the transitions taken (one failing validation is skipped).
    pub fn push_batch(&mut self, b: &maxent_proto::msg::TransitionBatch, stream_of: impl Fn(u16) -> u64) -> usize {
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut taken = 0;
        for k in 0..b.len() {
            let stream = stream_of(b.env_index[k]);
            let pushed = self.push_from(stream, Some(b.episode_step[k]), &b.obs[k * o..(k + 1) * o], &b.actions[k * a..(k + 1) * a], b.rewards[k], &b.next_obs[k * o..(k + 1) * o], b.terminated[k]);
            taken += usize::from(pushed.is_ok());
            if b.terminated[k] || b.truncated[k] {
                self.end_stream(stream);
            }
        }
        taken
    }

    /// [`ReplayBuffer::push`] for a transition of stream `stream` (an env
    /// of an actor) at step `step` of its episode. A step 0, or a step that
    /// does not follow the stream's last one (batches were lost, or the
    /// episode went unstable), ends the stream's running episode with the
    /// rewards it has and starts another.
    #[allow(clippy::too_many_arguments)]
    pub fn push_from(&mut self, stream: u64, step: Option<u32>, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool) -> Result<(), ReplayError> {
        self.check(obs, action, reward, next_obs)?;
        if let Some(adder) = &mut self.nstep {
            adder.add(stream, step, obs, action, reward, next_obs, terminated, &mut self.emitted);
            self.store_emitted();
            return Ok(());
        }
        if let (Some(st), Some(r)) = (step, &self.returns) {
            if st == 0 || r.open.get(&stream).is_some_and(|e| e.next_step != Some(st)) {
                self.end_stream(stream);
            }
        }
        let t = if terminated { 1.0 } else { 0.0 };
        if let Some(r) = &mut self.returns {
            if r.of_slot.len() < self.capacity {
                r.of_slot.push(f32::NAN);
            } else {
                if !r.of_slot[self.head].is_nan() {
                    r.known -= 1;
                }
                r.of_slot[self.head] = f32::NAN;
            }
            let e = r.open.entry(stream).or_default();
            e.inserts.push(self.inserted);
            e.sum += reward as f64;
            e.next_step = step.map(|s| s.saturating_add(1));
            if self.inserted % 4096 == 0 || r.open.len() > MAX_OPEN_EPISODES {
                r.prune(self.inserted, self.len as u64);
            }
        }
        self.store(obs, action, reward, next_obs, t, None);
        Ok(())
    }

    /// Stores what the n-step adder let out.
    fn store_emitted(&mut self) {
        let emitted = std::mem::take(&mut self.emitted);
        for e in &emitted {
            let t = if e.terminated { 1.0 } else { 0.0 };
            self.store(&e.obs, &e.action, e.reward, &e.next_obs, t, Some(e.discount));
        }
        self.emitted = emitted;
        self.emitted.clear();
    }

    /// Writes one transition at the head of the ring.
    fn store(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], t: f32, discount: Option<f32>) {
        if let Some(d) = discount {
            if self.discount.len() < self.capacity {
                self.discount.push(d);
            } else {
                self.discount[self.head] = d;
            }
        }
        if self.rewards.len() < self.capacity {
            self.obs.extend_from_slice(obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
            self.next_obs.extend_from_slice(next_obs);
            self.terminated.push(t);
        } else {
            let h = self.head;
            let (o, a) = (self.obs_dim, self.act_dim);
            self.obs[h * o..(h + 1) * o].copy_from_slice(obs);
            self.actions[h * a..(h + 1) * a].copy_from_slice(action);
            self.rewards[h] = reward;
            self.next_obs[h * o..(h + 1) * o].copy_from_slice(next_obs);
            self.terminated[h] = t;
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.inserted += 1;
    }

    /// Ends stream 0's running episode (`learner train`): its transitions get
    /// `episode_return` (the env's, unstable steps included) as their `R(e)`.
    /// Nothing for the uniform sampler.
    pub fn end_episode(&mut self, episode_return: f64) {
        self.flush_window(0);
        self.finish(0, Some(episode_return));
    }

    /// Ends stream `stream`'s running episode with the sum of the rewards
    /// it stored (the distributed learner: what arrived of the episode).
    pub fn end_stream(&mut self, stream: u64) {
        self.flush_window(stream);
        self.finish(stream, None);
    }

    /// Ends `stream`'s n-step window (a truncation, a gap, an unstable
    /// step): what it holds goes in with the returns it has.
    pub fn flush_window(&mut self, stream: u64) {
        if let Some(adder) = &mut self.nstep {
            adder.flush(stream, &mut self.emitted);
            self.store_emitted();
        }
    }

    /// Ends every running episode where it stands, each with the return of
    /// its stored rewards (`learner train`'s resume restarts the env).
    pub fn abandon_episode(&mut self) {
        if let Some(adder) = &mut self.nstep {
            adder.flush_all(&mut self.emitted);
            self.store_emitted();
        }
        let streams: Vec<u64> = self.returns.as_ref().map(|r| r.open.keys().copied().collect()).unwrap_or_default();
        for s in streams {
            self.end_stream(s);
        }
    }

    fn finish(&mut self, stream: u64, ret: Option<f64>) {
        let ring = (self.inserted, self.len as u64, self.capacity as u64, self.head as u64);
        if let Some(r) = &mut self.returns {
            if let Some(e) = r.open.remove(&stream) {
                r.assign(&e, ret.unwrap_or(e.sum), ring);
            }
        }
    }

    /// The share of minibatches the return-prioritised sampler ranked by
    /// return (step 4 of the module doc), since the start; `None` when uniform.
    pub fn prioritized_share(&self) -> Option<f64> {
        self.returns.as_ref().map(|r| if r.batches == 0 { 0.0 } else { r.ranked as f64 / r.batches as f64 })
    }

    /// Samples `size` transitions into `out`: uniformly with replacement, or
    /// by episode return (module doc).
    pub fn sample_into(&mut self, size: usize, rng: &mut impl Rng, out: &mut Batch) {
        assert!(self.len > 0, "sampling an empty replay buffer");
        let mut rows = std::mem::take(&mut out.rows);
        rows.clear();
        match self.returns.as_mut() {
            None => rows.extend((0..size).map(|_| rng.random_range(0..self.len))),
            Some(r) => r.draw(size, self.len, self.head, self.capacity, rng, &mut rows),
        }
        self.gather(&rows, out);
        out.rows = rows;
    }

    /// Copies the slots `rows` into `out`.
    fn gather(&self, rows: &[usize], out: &mut Batch) {
        let (o, a) = (self.obs_dim, self.act_dim);
        out.size = rows.len();
        for v in [&mut out.obs, &mut out.actions, &mut out.rewards, &mut out.next_obs, &mut out.terminated, &mut out.discount] {
            v.clear();
        }
        if !self.discount.is_empty() {
            out.discount.extend(rows.iter().map(|&i| self.discount[i]));
        }
        for &i in rows {
            out.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            out.actions.extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            out.rewards.push(self.rewards[i]);
            out.next_obs.extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            out.terminated.push(self.terminated[i]);
        }
    }

    /// The raw arrays in ring order (for checkpoints): obs, actions, rewards, next_obs, terminated.
    pub fn arrays(&self) -> [&[f32]; 5] {
        [&self.obs, &self.actions, &self.rewards, &self.next_obs, &self.terminated]
    }

    /// Per slot, in ring order, the n-step discount (for checkpoints); None for 1-step returns.
    pub fn discounts(&self) -> Option<&[f32]> {
        self.nstep.is_some().then_some(&self.discount[..])
    }

    /// Restores [`ReplayBuffer::discounts`] (after [`ReplayBuffer::restore`]):
    /// `None` is a checkpoint of 1-step transitions (each discounted by
    /// gamma). n-step transitions into a 1-step buffer are refused: their
    /// rewards are sums.
    pub fn restore_discounts(&mut self, discount: Option<Vec<f32>>) -> Result<(), ReplayError> {
        match (&self.nstep, discount) {
            (None, None) => Ok(()),
            (None, Some(_)) => Err(ReplayError::Invalid("the checkpoint's buffer holds n-step transitions: resume with its --n-step")),
            (Some(a), None) => {
                // 1-step rows: each discounted by gamma.
                let gamma = a.gamma();
                self.discount = vec![gamma; self.len];
                Ok(())
            }
            (Some(_), Some(d)) => {
                if d.len() != self.len {
                    return Err(ReplayError::Shape { what: "replay.discount", got: d.len(), expected: self.len });
                }
                if !d.iter().all(|x| x.is_finite() && (0.0..=1.0).contains(x)) {
                    return Err(ReplayError::Invalid("a discount outside [0, 1]"));
                }
                self.discount = d;
                Ok(())
            }
        }
    }

    /// The n-step adder's windows (for checkpoints: the steps of running
    /// episodes that have not left their window yet); None for 1-step returns.
    pub fn nstep_state(&self) -> Option<crate::nstep::NStepState> {
        self.nstep.as_ref().map(crate::nstep::NStep::state)
    }

    /// Checks [`ReplayBuffer::nstep_state`] against this buffer (its n, its
    /// sizes) without changing anything.
    pub fn check_nstep_state(&self, st: &crate::nstep::NStepState) -> Result<(), ReplayError> {
        let Some(adder) = &self.nstep else { return Err(ReplayError::NStep("the checkpoint holds n-step windows: resume with its --n-step".into())) };
        adder.clone().restore(st.clone(), self.obs_dim, self.act_dim).map_err(ReplayError::NStep)
    }

    /// Restores [`ReplayBuffer::nstep_state`] (checked first by
    /// [`ReplayBuffer::check_nstep_state`]); `None` (a checkpoint written
    /// before the windows were saved) leaves the windows empty.
    pub fn restore_nstep(&mut self, st: Option<crate::nstep::NStepState>) -> Result<(), ReplayError> {
        match (&mut self.nstep, st) {
            (_, None) => Ok(()),
            (None, Some(_)) => Err(ReplayError::NStep("the checkpoint holds n-step windows: resume with its --n-step".into())),
            (Some(adder), Some(st)) => adder.restore(st, self.obs_dim, self.act_dim).map_err(ReplayError::NStep),
        }
    }

    /// Ring position and counters (for checkpoints).
    pub fn position(&self) -> (usize, usize, u64) {
        (self.head, self.len, self.inserted)
    }

    /// The return-prioritised sampler's state (for checkpoints): each
    /// slot's `R(e)` (NaN: its episode is running) and the rest
    /// ([`ReturnMeta`]: the running episodes, the counters). `None` for the
    /// uniform sampler.
    pub fn return_state(&self) -> Option<(&[f32], ReturnMeta)> {
        self.returns.as_ref().map(|r| (&r.of_slot[..], ReturnMeta { open: r.open.clone(), batches: r.batches, ranked: r.ranked }))
    }

    /// Restores [`ReplayBuffer::return_state`] (after [`ReplayBuffer::restore`]).
    /// Without a saved state (a checkpoint of a uniform run) the stored
    /// transitions' returns are unknown: they stay out of the candidates,
    /// and only episodes stored from now on are ranked.
    pub fn restore_returns(&mut self, state: Option<(Vec<f32>, ReturnMeta)>) -> Result<(), ReplayError> {
        let (len, inserted) = (self.len, self.inserted);
        let Some(r) = self.returns.as_mut() else { return Ok(()) };
        match state {
            Some((of_slot, meta)) => {
                if of_slot.len() != len || meta.open.values().flat_map(|e| &e.inserts).any(|&k| k >= inserted) {
                    return Err(ReplayError::Shape { what: "replay.episode_return", got: of_slot.len(), expected: len });
                }
                r.known = of_slot.iter().filter(|x| !x.is_nan()).count();
                r.of_slot = of_slot;
                (r.open, r.batches, r.ranked) = (meta.open, meta.batches, meta.ranked);
            }
            None => {
                r.of_slot = vec![f32::NAN; len];
                (r.known, r.open) = (0, BTreeMap::new());
            }
        }
        Ok(())
    }

    /// Restores a buffer from [`ReplayBuffer::arrays`] and [`ReplayBuffer::position`].
    pub fn restore(&mut self, arrays: [Vec<f32>; 5], head: usize, len: usize, inserted: u64) -> Result<(), ReplayError> {
        let [obs, actions, rewards, next_obs, terminated] = arrays;
        let n = rewards.len();
        let bad = |what, got, expected| ReplayError::Shape { what, got, expected };
        if n > self.capacity || len != n || head >= self.capacity.max(1) {
            return Err(bad("rewards", n, len));
        }
        // A partly full ring has written slots 0..len in order: its head is len.
        if len < self.capacity && head != len {
            return Err(bad("head", head, len));
        }
        if obs.len() != n * self.obs_dim || next_obs.len() != n * self.obs_dim {
            return Err(bad("obs", obs.len(), n * self.obs_dim));
        }
        if actions.len() != n * self.act_dim || terminated.len() != n {
            return Err(bad("action", actions.len(), n * self.act_dim));
        }
        // Validated like wire data: what a poisoned file could hold never enters the buffer.
        if inserted < len as u64 {
            return Err(bad("inserted", inserted as usize, len));
        }
        for (what, v) in [("obs", &obs), ("next_obs", &next_obs), ("reward", &rewards), ("action", &actions)] {
            if !v.iter().all(|x| x.is_finite()) {
                return Err(ReplayError::NotFinite(what));
            }
        }
        if !terminated.iter().all(|&t| t == 0.0 || t == 1.0) {
            return Err(ReplayError::Invalid("a terminated flag that is not 0 or 1"));
        }
        (self.obs, self.actions, self.rewards, self.next_obs, self.terminated) = (obs, actions, rewards, next_obs, terminated);
        (self.head, self.len, self.inserted) = (head, len, inserted);
        // Discounts: gamma (1-step rows) until restore_discounts says otherwise.
        self.discount = self.nstep.as_ref().map_or(vec![], |a| vec![a.gamma(); len]);
        // Episode returns unknown until restore_returns says otherwise.
        self.restore_returns(None)

    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// `--n-step 3`: the stored rows are the adder's (rewards summed, the
    /// state 3 steps on, per-row discounts), a sampled batch carries the
    /// discounts, and `n = 1` stores exactly what the plain buffer does.
    #[test]
    fn n_step_rows_carry_their_discounts_and_one_step_is_the_plain_buffer() {
        let mut b = ReplayBuffer::new(16, 1, 1).unwrap().with_n_step(3, 0.5).unwrap();
        for t in 0..4u32 {
            b.push_from(9, Some(t), &[t as f32], &[0.0], 1.0, &[t as f32 + 1.0], t == 3).unwrap();
        }
        assert_eq!(b.len(), 4, "the termination flushed the window");
        assert_eq!(b.discounts().unwrap(), &[0.125, 0.125, 0.25, 0.5]);
        assert_eq!(&b.rewards[..], &[1.75, 1.75, 1.5, 1.0]);
        assert_eq!(&b.next_obs[..], &[3.0, 4.0, 4.0, 4.0]);
        assert_eq!(&b.terminated[..], &[0.0, 1.0, 1.0, 1.0]);
        let mut batch = Batch::default();
        b.sample_into(8, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1), &mut batch);
        for k in 0..8 {
            assert_eq!(batch.discount[k], b.discounts().unwrap()[batch.rows[k]]);
        }
        // A truncation: the caller ends the stream, the window goes in bootstrapping.
        b.push_from(9, Some(0), &[10.0], &[0.0], 2.0, &[11.0], false).unwrap();
        assert_eq!(b.len(), 4);
        b.end_stream(9);
        assert_eq!((b.len(), b.rewards[4], b.terminated[4], b.discounts().unwrap()[4]), (5, 2.0, 0.0, 0.5));
        // n = 1: the plain buffer, bit for bit, with no discount column.
        let mut plain = ReplayBuffer::new(16, 1, 1).unwrap();
        let mut one = ReplayBuffer::new(16, 1, 1).unwrap().with_n_step(1, 0.99).unwrap();
        for t in 0..5u32 {
            plain.push_from(1, Some(t), &[t as f32], &[0.1], 0.3, &[t as f32 + 1.0], false).unwrap();
            one.push_from(1, Some(t), &[t as f32], &[0.1], 0.3, &[t as f32 + 1.0], false).unwrap();
        }
        assert_eq!(plain, one);
        assert!(one.discounts().is_none());
        let (mut x, mut y) = (Batch::default(), Batch::default());
        plain.sample_into(4, &mut rand_chacha::ChaCha8Rng::seed_from_u64(2), &mut x);
        one.sample_into(4, &mut rand_chacha::ChaCha8Rng::seed_from_u64(2), &mut y);
        assert_eq!(x, y);
        assert!(x.discount.is_empty());
        // Refused: n = 0, and n-step with the return-prioritised sampler.
        assert!(ReplayBuffer::new(4, 1, 1).unwrap().with_n_step(0, 0.99).is_err());
        let rp = ReplayBuffer::new(4, 1, 1).unwrap().with_sampler(Sampler::ReturnPrioritized(ReturnPriority::default()));
        assert!(rp.with_n_step(3, 0.99).is_err());
    }

    #[test]
    fn restore_refuses_a_head_that_breaks_fifo_order() {
        let mut b = ReplayBuffer::new(4, 1, 1).unwrap();
        let arrays = || [vec![0.0; 2], vec![0.0; 2], vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]];
        assert!(b.restore(arrays(), 0, 2, 2).is_err(), "partly full: the head must be len");
        assert!(b.restore(arrays(), 2, 2, 2).is_ok());
        let full = || [vec![0.0; 4], vec![0.0; 4], vec![0.0; 4], vec![0.0; 4], vec![0.0; 4]];
        assert!(b.restore(full(), 3, 4, 9).is_ok(), "full: any head");
        // Poison is refused, and leaves the buffer as it was.
        let with = |k: usize, x: f32| {
            let mut a = full();
            a[k][1] = x;
            a
        };
        for (k, x, why) in [(0, f32::NAN, "obs"), (2, f32::INFINITY, "reward"), (1, f32::NAN, "action"), (4, 0.5, "terminated")] {
            assert!(b.restore(with(k, x), 3, 4, 9).is_err(), "{why} {x}");
        }
        assert!(b.restore(full(), 3, 4, 2).is_err(), "fewer inserted than stored");
        assert_eq!(b.position(), (3, 4, 9));
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut b = ReplayBuffer::new(3, 1, 1).unwrap();
        for i in 0..5 {
            b.push(&[i as f32], &[0.0], i as f32, &[0.0], i == 4).unwrap();
        }
        assert_eq!(b.len(), 3);
        assert_eq!(b.inserted(), 5);
        let mut seen: Vec<f32> = b.arrays()[2].to_vec();
        seen.sort_by(f32::total_cmp);
        assert_eq!(seen, vec![2.0, 3.0, 4.0]);
    }

    #[test]
    fn bad_transitions_are_rejected_and_not_stored() {
        let mut b = ReplayBuffer::new(4, 2, 1).unwrap();
        assert!(matches!(b.push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false), Err(ReplayError::Shape { .. })));
        assert!(matches!(b.push(&[0.0, f32::NAN], &[0.0], 0.0, &[0.0, 0.0], false), Err(ReplayError::NotFinite("obs"))));
        assert!(matches!(b.push(&[0.0, 0.0], &[0.0], f32::INFINITY, &[0.0, 0.0], false), Err(ReplayError::NotFinite("reward"))));
        assert!(b.is_empty());
    }

    #[test]
    fn too_large_is_a_clear_error() {
        // Humanoid at 1e9 transitions (~2.9 TB) cannot fit on any test machine.
        let e = ReplayBuffer::new(1_000_000_000, 348, 17).unwrap_err();
        assert!(matches!(e, ReplayError::TooLarge { .. }));
        assert!(e.to_string().contains("--buffer-size"), "{e}");
        assert_eq!(ReplayBuffer::bytes_per_transition(348, 17), 2860);
    }

    #[test]
    fn sampling_is_seeded_and_uniform_over_the_contents() {
        let mut b = ReplayBuffer::new(10, 1, 1).unwrap();
        for i in 0..10 {
            b.push(&[i as f32], &[0.0], i as f32, &[0.0], false).unwrap();
        }
        let (mut x, mut y) = (Batch::default(), Batch::default());
        b.sample_into(1000, &mut rand_chacha::ChaCha8Rng::seed_from_u64(5), &mut x);
        b.sample_into(1000, &mut rand_chacha::ChaCha8Rng::seed_from_u64(5), &mut y);
        assert_eq!(x, y);
        let mut counts = [0; 10];
        for r in &x.rewards {
            counts[*r as usize] += 1;
        }
        assert!(counts.iter().all(|&c| c > 60 && c < 140), "{counts:?}");
    }

    fn prioritized(capacity: usize, recent: usize) -> ReplayBuffer {
        ReplayBuffer::new(capacity, 1, 1).unwrap().with_sampler(Sampler::ReturnPrioritized(ReturnPriority { threshold: 0.5, recent }))
    }

    /// The slots the sampler picks from candidates `cand` (module doc, steps 3-4).
    fn pick(returns: &[f64], cand: &[usize], b: usize) -> (Vec<usize>, bool) {
        let (p, q) = cand.split_at(b);
        let dot: f64 = p.iter().zip(q).map(|(x, y)| returns[*x] * returns[*y]).sum();
        let n = |v: &[usize]| v.iter().map(|i| returns[*i] * returns[*i]).sum::<f64>().sqrt();
        if dot / (n(p) * n(q)) < 0.5 {
            let mut c = cand.to_vec();
            c.sort_by(|x, y| returns[*y].total_cmp(&returns[*x]));
            (c[..b].to_vec(), true)
        } else {
            (p.to_vec(), false)
        }
    }

    #[test]
    fn return_prioritized_draws_with_the_exact_probabilities() {
        // Six one-step episodes with returns of both signs, B = 2: every
        // ordered draw of 4 distinct candidates (6*5*4*3 = 360, equally
        // likely) is enumerated for the exact chance of each slot and of a
        // ranked minibatch; 40,000 minibatches must agree (chi-square).
        let returns = [-3.0, -1.0, 0.5, 2.0, 4.0, 8.0];
        let mut buf = prioritized(6, 0);
        for (i, r) in returns.iter().enumerate() {
            buf.push(&[i as f32], &[0.0], *r as f32, &[0.0], true).unwrap();
            buf.end_episode(*r);
        }
        let (mut expected, mut ranked_p) = ([0.0f64; 6], 0.0);
        let mut draws = 0.0;
        for a in 0..6 {
            for b in 0..6 {
                for c in 0..6 {
                    for d in 0..6 {
                        let v = [a, b, c, d];
                        if (0..4).any(|i| (i + 1..4).any(|j| v[i] == v[j])) {
                            continue;
                        }
                        let (rows, ranked) = pick(&returns, &v, 2);
                        draws += 1.0;
                        ranked_p += ranked as u8 as f64;
                        for r in rows {
                            expected[r] += 1.0;
                        }
                    }
                }
            }
        }
        assert_eq!(draws, 360.0);
        ranked_p /= draws;
        assert!(ranked_p > 0.1 && ranked_p < 0.9, "both branches are exercised ({ranked_p})");
        let n = 40_000;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut counts, mut out) = ([0u64; 6], Batch::default());
        for _ in 0..n {
            buf.sample_into(2, &mut rng, &mut out);
            for &r in &out.rows {
                counts[r] += 1;
            }
            assert_eq!(out.rewards, out.rows.iter().map(|&r| returns[r] as f32).collect::<Vec<_>>());
        }
        let chi2: f64 = (0..6)
            .map(|i| {
                let e = expected[i] / (draws * 2.0) * (2 * n) as f64;
                (counts[i] as f64 - e).powi(2) / e
            })
            .sum();
        // 5 degrees of freedom: P(chi2 > 20.5) = 0.001.
        assert!(chi2 < 20.5, "chi2 {chi2:.1}: counts {counts:?}, expected {:?}", expected.map(|e| e / (draws * 2.0) * (2 * n) as f64));
        // The highest-return slot is favoured over the lowest.
        assert!(counts[5] > counts[0] * 3 / 2, "{counts:?}");
        let share = buf.prioritized_share().unwrap();
        let sd = (ranked_p * (1.0 - ranked_p) / n as f64).sqrt();
        assert!((share - ranked_p).abs() < 4.0 * sd, "ranked share {share} vs exact {ranked_p}");
    }

    #[test]
    fn return_prioritized_mixes_in_the_newest_transitions() {
        // A ring of 5 after 8 insertions (slots hold insertions 3..8), two
        // ended episodes and one running: rows 0 and 1 are insertions 7 and 6.
        let mut buf = prioritized(5, 2);
        for k in 0..8 {
            buf.push(&[k as f32], &[0.0], k as f32, &[0.0], false).unwrap();
            if k == 3 || k == 5 {
                buf.end_episode(k as f64);
            }
        }
        let (mut rng, mut out) = (rand_chacha::ChaCha8Rng::seed_from_u64(1), Batch::default());
        for _ in 0..200 {
            buf.sample_into(4, &mut rng, &mut out);
            assert_eq!(&out.rewards[..2], &[7.0, 6.0], "the newest two, running episode included");
            // The other rows are candidates: insertions 3..5 of ended episodes, never the running 6, 7.
            assert!(out.rewards[2..].iter().all(|r| (3.0..=5.0).contains(r)), "{:?}", out.rewards);
        }
    }

    #[test]
    fn return_prioritized_never_draws_a_running_episode_and_falls_back_when_none_ended() {
        let mut buf = prioritized(100, 0);
        for k in 0..10 {
            buf.push(&[k as f32], &[0.0], 1.0, &[0.0], false).unwrap();
        }
        let (mut rng, mut out) = (rand_chacha::ChaCha8Rng::seed_from_u64(2), Batch::default());
        // No episode has ended: uniform over everything.
        let mut seen = [false; 10];
        for _ in 0..100 {
            buf.sample_into(8, &mut rng, &mut out);
            out.rows.iter().for_each(|&r| seen[r] = true);
        }
        assert!(seen.iter().all(|&s| s), "uniform fallback covers the buffer");
        buf.end_episode(10.0);
        for k in 10..40 {
            buf.push(&[k as f32], &[0.0], 1.0, &[0.0], false).unwrap();
        }
        for _ in 0..200 {
            buf.sample_into(8, &mut rng, &mut out);
            // Ten candidates for 16 draws: with replacement, all from the ended episode.
            assert!(out.rows.iter().all(|&r| r < 10), "{:?}", out.rows);
        }
        // Overwriting forgets returns: a ring of 4 ends up with only the running episode.
        let mut small = prioritized(4, 0);
        for k in 0..4 {
            small.push(&[k as f32], &[0.0], 1.0, &[0.0], false).unwrap();
        }
        small.end_episode(4.0);
        for k in 4..8 {
            small.push(&[k as f32], &[0.0], 1.0, &[0.0], false).unwrap();
        }
        assert_eq!(small.returns.as_ref().unwrap().known, 0);
        small.end_episode(4.0);
        assert_eq!(small.returns.as_ref().unwrap().known, 4);
    }

    #[test]
    fn return_prioritized_with_few_known_returns_falls_back_instead_of_spinning() {
        // 5 ended transitions in 10,000 (a uniform run's buffer resumed):
        // candidates are ~1 in 2,000 draws, so minibatches are uniform
        // draws until more episodes end, not millions of rejections.
        let mut buf = prioritized(10_000, 0);
        for k in 0..5 {
            buf.push(&[k as f32], &[0.0], 1.0, &[0.0], false).unwrap();
        }
        buf.end_episode(5.0);
        for k in 5..10_000 {
            buf.push_from(7, Some(k), &[k as f32], &[0.0], 1.0, &[0.0], false).unwrap();
        }
        let (mut rng, mut out) = (rand_chacha::ChaCha8Rng::seed_from_u64(4), Batch::default());
        let t = std::time::Instant::now();
        buf.sample_into(8, &mut rng, &mut out);
        assert_eq!(out.rows.len(), 8);
        assert!(out.rows.iter().any(|&r| r >= 5), "a uniform draw over the buffer: {:?}", out.rows);
        assert!(t.elapsed().as_secs_f64() < 1.0);
        // A return that is not finite leaves the episode unknown (and the count right).
        let mut b = prioritized(10, 0);
        b.push(&[0.0], &[0.0], 1.0, &[0.0], false).unwrap();
        b.end_episode(f64::NAN);
        assert_eq!(b.returns.as_ref().unwrap().known, 0);
    }

    #[test]
    fn return_prioritized_state_restores_exactly() {
        let mut a = prioritized(50, 1);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut ep = 0.0;
        for k in 0..80 {
            let r: f32 = rng.random_range(-1.0..2.0);
            a.push(&[k as f32], &[r], r, &[0.0], false).unwrap();
            ep += r as f64;
            if k % 7 == 6 {
                a.end_episode(ep);
                ep = 0.0;
            }
        }
        let mut out = Batch::default();
        for _ in 0..5 {
            a.sample_into(8, &mut rng, &mut out);
        }
        // What a checkpoint holds, into a fresh buffer.
        let mut b = prioritized(50, 1);
        let (head, len, inserted) = a.position();
        b.restore(a.arrays().map(|x| x.to_vec()), head, len, inserted).unwrap();
        let (of_slot, st) = a.return_state().unwrap();
        b.restore_returns(Some((of_slot.to_vec(), st.clone()))).unwrap();
        assert_eq!(a, b);
        // The same future: draws, the running episode's end, the counters.
        let (mut ra, mut rb) = (rng.clone(), rng.clone());
        let (mut oa, mut ob) = (Batch::default(), Batch::default());
        for k in 80..120 {
            for buf in [&mut a, &mut b] {
                buf.push(&[k as f32], &[0.0], 0.5, &[0.0], false).unwrap();
                if k % 9 == 0 {
                    buf.end_episode(k as f64);
                }
            }
            a.sample_into(8, &mut ra, &mut oa);
            b.sample_into(8, &mut rb, &mut ob);
            assert_eq!(oa, ob);
        }
        assert_eq!(a.prioritized_share(), b.prioritized_share());
        // A uniform run's checkpoint: returns unknown, the next episode alone is ranked.
        let mut c = prioritized(50, 0);
        let (head, len, inserted) = a.position();
        c.restore(a.arrays().map(|x| x.to_vec()), head, len, inserted).unwrap();
        c.push(&[1.0], &[0.0], 1.0, &[0.0], false).unwrap();
        c.end_episode(1.0);
        assert_eq!(c.returns.as_ref().unwrap().known, 1);
        assert!(a.restore_returns(Some((vec![0.0; 3], st))).is_err(), "a state of the wrong length is refused");
    }
}
