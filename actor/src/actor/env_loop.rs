//! The env loop, on its own thread: steps the envs with the actor's
//! actions, queues batches in the outbox, and holds while the learner
//! pauses, the flow-control window is full, or the sender falls behind.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use maxent_env::lockstep::{policy_version_for, EnvGroup, GroupState};
use maxent_env::VecEnv;
use maxent_proto::msg::{Control, EpisodeResult, Lockstep};
use maxent_proto::EnvSpec;

use super::outbox::{Outbox, OUTBOX_HIGH_WATER};
use super::status::ActorStats;
use super::{Actor, ActorConfig, Wake, WeightSlot};

/// A learner that is there but has acknowledged nothing new for this long
/// (it refused what was in flight) does not hold the actor back: the flow
/// control window slides.
pub const ACK_TIMEOUT: Duration = Duration::from_secs(2);

/// Transitions per batch: `--batch-size`, or the learner's advised window
/// (its error buffer shared among the actors alive, in transitions; 0: no
/// advice) where that is smaller. With 64 actors and a 1000-update error
/// buffer the window is 15 transitions: batches of 64, one in flight per
/// actor, overshot the rate limiter by ~8000 transitions each time it let
/// the actors go, and it then held them for ~40 s (measured: a 4 s burst,
/// then a pause, policy lag 13.6 versions).
pub fn batch_len(batch_size: usize, window: u64) -> usize {
    let b = batch_size.max(1);
    if window == 0 {
        b
    } else {
        b.min(usize::try_from(window).unwrap_or(usize::MAX))
    }
}

/// Flow control: at most `--max-unacked` batches (or the learner's advised
/// window) beyond the learner's acknowledgement, also while the learner is
/// away: then the outbox holds at most the window, and a learner that comes
/// back is not flooded with data it did not ask for.
#[derive(Debug, Default)]
struct FlowControl {
    /// Batches made before this learner epoch are not its to acknowledge: (epoch, batches made then).
    ack_floor: (u64, u64),
    last_ack: u64,
    blocked_since: Option<Instant>,
}

impl FlowControl {
    /// Whether the window is full. `made`: (batches made, incarnation).
    fn full(&mut self, (made, incarnation): (u64, u64), c: &Control, cfg: &ActorConfig, stats: &ActorStats, learner_alive: bool) -> bool {
        let acked = if stats.acked_incarnation.load(Ordering::Relaxed) == incarnation { stats.acked_next_seq.load(Ordering::Relaxed) } else { 0 };
        if self.ack_floor.0 != c.epoch {
            self.ack_floor = (c.epoch, made);
        }
        if acked != self.last_ack {
            (self.last_ack, self.blocked_since) = (acked, None);
        }
        // The learner's advice: its error buffer shared among the actors alive.
        let window = if c.window > 0 { (c.window / batch_len(cfg.batch_size, c.window) as u64).max(1).min(cfg.max_unacked as u64) } else { cfg.max_unacked as u64 };
        let full = made.saturating_sub(acked.max(self.ack_floor.1)) >= window;
        if !full {
            self.blocked_since = None;
        } else if learner_alive && self.blocked_since.get_or_insert_with(Instant::now).elapsed() > ACK_TIMEOUT {
            // The learner is there but has acknowledged nothing for a while
            // (it refused what was in flight): slide the window rather than
            // wait forever.
            stats.ack_timeouts.fetch_add(1, Ordering::Relaxed);
            (self.ack_floor.1, self.blocked_since) = (made, None);
        }
        full && self.ack_floor.1 != made
    }
}

/// What the env loop runs with.
pub(super) struct EnvLoop {
    pub cfg: ActorConfig,
    pub spec: EnvSpec,
    pub id: String,
    /// The seed of this actor's envs (env `i` resets first with `seed + i`).
    pub seed: u64,
    /// The run's seed (a lockstep actor's action RNGs are the run's).
    pub seed_of_run: u64,
    pub stop: Arc<AtomicBool>,
    pub stats: Arc<ActorStats>,
    pub outbox: Arc<Outbox>,
    pub control: Arc<Mutex<Control>>,
    pub slot: WeightSlot,
    pub wake: Arc<Wake>,
    pub learner_alive: Arc<AtomicBool>,
    pub episodes: tokio::sync::mpsc::UnboundedSender<EpisodeResult>,
    /// A lockstep run's schedule and this actor's place in it.
    pub lockstep: Option<(Lockstep, usize)>,
}

/// A lockstep actor resends the batches it has no acknowledgement for
/// after this long without a new one (a batch lost with a zenoh session
/// would stall the run for good).
pub const RESEND_AFTER: Duration = Duration::from_secs(2);

impl EnvLoop {
    /// Counts the episodes that ended in `step` and queues their results for the learner.
    fn report_episodes(&self, step: &maxent_env::VecStep, actor: &Actor) {
        for &(_, ret, len) in &step.episodes {
            self.stats.episodes.fetch_add(1, Ordering::Relaxed);
            self.stats.last_episode_return.store(ret.to_bits(), Ordering::Relaxed);
            let _ = self.episodes.send(EpisodeResult { actor_id: self.id.clone(), episode_return: ret, length: len, eval: self.cfg.eval, policy_version: actor.applied().1 });
        }
    }
}

/// A lockstep actor's plan: its envs' action RNGs and the next tick.
struct Plan {
    schedule: Lockstep,
    group: EnvGroup,
    tick: u64,
    /// The batches sent and not acknowledged yet (seq, bytes), and when the acknowledgement last moved.
    unacked: std::collections::VecDeque<(u64, Vec<u8>)>,
    ack_moved: (u64, Instant),
    /// The learner epoch the plan started under (another: the learner restarted).
    epoch: u64,
}

impl Plan {
    fn new(schedule: Lockstep, index: usize, seed: u64) -> Plan {
        let e = schedule.envs as u64;
        let total = schedule.actors.len() as u64 * e;
        let group = EnvGroup::new(seed, index as u64 * e, schedule.envs as usize, total);
        Plan { schedule, group, tick: 0, epoch: 0, unacked: Default::default(), ack_moved: (0, Instant::now()) }
    }

    /// Forgets what the learner acknowledged; after [`RESEND_AFTER`]
    /// without a new acknowledgement, queues the rest again. Returns the batches queued.
    fn resend(&mut self, acked: u64, outbox: &Outbox) -> u64 {
        while self.unacked.front().is_some_and(|(seq, _)| *seq < acked) {
            self.unacked.pop_front();
        }
        if acked != self.ack_moved.0 {
            self.ack_moved = (acked, Instant::now());
            return 0;
        }
        if self.unacked.is_empty() || self.ack_moved.1.elapsed() < RESEND_AFTER || outbox.len() > 0 {
            return 0;
        }
        for (_, b) in &self.unacked {
            outbox.push(b.clone());
        }
        self.ack_moved.1 = Instant::now();
        self.unacked.len() as u64
    }

    /// A resumed run: this actor's envs as the learner's checkpoint holds
    /// them (`schedule.states[index]`), from `schedule.start_tick` on.
    fn resume(&mut self, index: usize, venv: &mut VecEnv, actor: &mut Actor) -> anyhow::Result<()> {
        let start = self.schedule.start_tick;
        if start == 0 {
            return Ok(());
        }
        let text = self.schedule.states.get(index).ok_or_else(|| anyhow::anyhow!("lockstep: the learner's checkpoint holds no state for actor {index}"))?;
        let state: GroupState = serde_json::from_str(text).map_err(|e| anyhow::anyhow!("lockstep: the learner's state of this actor's envs: {e}"))?;
        let tick = state.restore(&mut self.group, venv, &mut actor.episode_step).map_err(|e| anyhow::anyhow!("lockstep: the learner's state of this actor's envs: {e}"))?;
        anyhow::ensure!(tick == start, "lockstep: the state is of tick {tick}, the run goes on from tick {start}");
        actor.observe_first(venv.obs());
        actor.seq = start;
        self.tick = start;
        tracing::info!(tick = start, "lockstep: the envs go on from the learner's checkpoint");
        Ok(())
    }

    /// The policy version this tick must act with, if it acts with one.
    fn version_needed(&self) -> Option<u64> {
        self.group.needs_policy(self.tick, self.schedule.start_steps).then(|| policy_version_for(self.tick, self.schedule.sync_ticks))
    }
}

/// The env loop's state between steps.
struct Loop {
    l: EnvLoop,
    flow: FlowControl,
    /// The evaluator's last evaluated policy (epoch, version).
    evaluated_version: (u64, u64),
    plan: Option<Plan>,
}

impl Loop {
    /// How long to hold before looking again (woken early by a control or
    /// new weights), or `None`: step now.
    fn hold(&mut self, actor: &Actor, c: &Control) -> Option<Duration> {
        let l = &self.l;
        if l.cfg.eval {
            // One deterministic episode per new policy version.
            return (actor.applied() == self.evaluated_version || c.warmup).then_some(Duration::from_millis(100));
        }
        if c.paused {
            // Until the control or the weights change (the stop flag: within 100 ms).
            return Some(Duration::from_millis(100));
        }
        if let Some(plan) = self.plan.as_mut() {
            let (_, incarnation) = actor.made();
            let acked = if l.stats.acked_incarnation.load(Ordering::Relaxed) == incarnation { l.stats.acked_next_seq.load(Ordering::Relaxed) } else { 0 };
            if l.learner_alive.load(Ordering::Relaxed) {
                let n = plan.resend(acked.max(plan.schedule.start_tick), &l.outbox);
                l.stats.lockstep_resends.fetch_add(n, Ordering::Relaxed);
            }
        }
        if let Some(need) = self.plan.as_ref().and_then(Plan::version_needed) {
            if actor.applied().1 < need {
                // A lockstep tick acts with its policy version, never an older one.
                l.stats.lockstep_waits.fetch_add(1, Ordering::Relaxed);
                return Some(Duration::from_millis(100));
            }
        }
        // A lockstep actor never slides its window without an acknowledgement:
        // the learner holds its batches until every actor's tick is in, and
        // what it sent beyond its window could only be refused (too far ahead).
        let may_slide = l.learner_alive.load(Ordering::Relaxed) && self.plan.is_none();
        if l.cfg.max_unacked > 0 && self.flow.full(actor.made(), c, &l.cfg, &l.stats, may_slide) {
            // Until the next control (its acknowledgements), or 100 ms.
            l.stats.flow_waits.fetch_add(1, Ordering::Relaxed);
            return Some(Duration::from_millis(100));
        }
        if l.learner_alive.load(Ordering::Relaxed) && l.outbox.len() >= OUTBOX_HIGH_WATER {
            // The link carries less than the envs make (a WAN, a warm-up at
            // full speed): wait for the sender instead of queueing. The
            // outbox is for a learner that is away, not a send queue, and
            // what is queued here the learner's rate limiter cannot see.
            return Some(Duration::from_millis(20));
        }
        None
    }

    /// One step of every env; episodes reported, the batch queued when full.
    fn step(&mut self, actor: &mut Actor, venv: &mut VecEnv, c: &Control) -> anyhow::Result<()> {
        if self.plan.is_some() {
            return self.lockstep_step(actor, venv);
        }
        let l = &self.l;
        let (unit, scaled) = actor.select_action(c.warmup && !l.cfg.eval, l.cfg.eval);
        let step = venv.step(&scaled)?;
        l.stats.env_steps.fetch_add(venv.len() as u64, Ordering::Relaxed);
        l.report_episodes(&step, actor);
        if l.cfg.eval && !step.episodes.is_empty() {
            self.evaluated_version = actor.applied();
        }
        if l.cfg.eval {
            actor.observe_first(&step.obs);
        } else if let Some(b) = actor.observe(&unit, &step, batch_len(l.cfg.batch_size, c.window)) {
            let dropped = l.outbox.push(b);
            l.stats.batches_dropped.fetch_add(dropped as u64, Ordering::Relaxed);
        }
        Ok(())
    }
}

impl Loop {
    /// One lockstep tick: every env acts as [`EnvGroup::act`] says, with the
    /// policy version of the tick (checked: a newer one means this actor's
    /// trajectory is no longer the run's), and the tick's batch (sequence
    /// number = the tick, empty if every step was unstable) is queued.
    fn lockstep_step(&mut self, actor: &mut Actor, venv: &mut VecEnv) -> anyhow::Result<()> {
        let Some(plan) = self.plan.as_mut() else { return Ok(()) };
        let l = &self.l;
        let epoch = l.stats.learner_epoch.load(Ordering::Relaxed);
        if plan.epoch == 0 {
            plan.epoch = epoch;
        }
        anyhow::ensure!(
            epoch == plan.epoch,
            "lockstep: the learner restarted (epoch {epoch}); this actor's envs are past its checkpoint: start the actor again to go on from the learner's checkpoint tick"
        );
        let need = plan.version_needed();
        if let Some(v) = need {
            anyhow::ensure!(
                actor.applied().1 == v,
                "lockstep: tick {} acts with policy version {v} but version {} is applied (the learner is ahead of this actor: it restarted or another process holds this id)",
                plan.tick,
                actor.applied().1
            );
        }
        let policy = need.and(actor.policy.as_ref());
        let acts = plan.group.act(plan.tick, plan.schedule.start_steps, policy, &l.spec, &actor.obs);
        if acts.failed > 0 {
            actor.stats.refused.count("policy/failed_to_act", "policy", &format_args!("{} envs acted at random at tick {}", acts.failed, plan.tick));
        }
        actor.random = acts.random;
        let step = venv.step(&acts.scaled)?;
        l.stats.env_steps.fetch_add(venv.len() as u64, Ordering::Relaxed);
        l.report_episodes(&step, actor);
        let ct = plan.schedule.checkpoint_ticks;
        if ct > 0 && (plan.tick + 1) % ct == 0 {
            // The learner checkpoints after this tick: the envs as they stand for the next.
            let next_steps: Vec<u32> = actor.episode_step.iter().zip(&step.steps).map(|(&t, s)| if s.terminated || s.truncated { 0 } else { t + 1 }).collect();
            let state = GroupState::take(plan.tick + 1, &plan.group, venv, &next_steps);
            actor.pending.lockstep_state = Some(serde_json::to_string(&state)?);
        }
        if let Some(b) = actor.observe(&acts.unit, &step, 0) {
            plan.unacked.push_back((plan.tick, b.clone()));
            let dropped = l.outbox.push(b);
            l.stats.batches_dropped.fetch_add(dropped as u64, Ordering::Relaxed);
        }
        plan.tick += 1;
        l.stats.lockstep_tick.store(plan.tick, Ordering::Relaxed);
        Ok(())
    }
}

/// Runs the env loop until the stop flag is set or an env fails.
pub(super) fn run(l: EnvLoop) -> anyhow::Result<()> {
    let n = if l.cfg.eval { 1 } else { l.cfg.envs };
    let mut venv = VecEnv::new(&l.spec.id, &l.cfg.model, n, l.cfg.env_threads, l.seed)?;
    let mut actor = Actor::new(l.id.clone(), l.spec.clone(), n, l.seed, l.slot.clone(), l.stats.clone());
    actor.observe_first(venv.obs());
    let mut plan = l.lockstep.clone().map(|(schedule, index)| (Plan::new(schedule, index, l.seed_of_run), index));
    if let Some((p, index)) = plan.as_mut() {
        p.resume(*index, &mut venv, &mut actor)?;
    }
    let mut lp = Loop { l, flow: FlowControl::default(), evaluated_version: (0, 0), plan: plan.map(|(p, _)| p) };
    while !lp.l.stop.load(Ordering::Relaxed) {
        let seen = lp.l.wake.generation();
        actor.update();
        let c = lp.l.control.lock().unwrap_or_else(|e| e.into_inner()).clone();
        match lp.hold(&actor, &c) {
            Some(wait) => lp.l.wake.wait(seen, wait),
            None => lp.step(&mut actor, &mut venv, &c)?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the learner acknowledged is forgotten; the rest is queued again
    /// once the acknowledgement has not moved for RESEND_AFTER, and not
    /// again while the outbox still holds it.
    #[test]
    fn unacknowledged_lockstep_batches_are_sent_again_after_a_while() {
        let schedule = Lockstep { actors: vec!["a".into()], envs: 1, sync_ticks: 1, start_steps: 0, checkpoint_ticks: 0, start_tick: 0, states: vec![] };
        let mut p = Plan::new(schedule, 0, 1);
        for s in 0..3u8 {
            p.unacked.push_back((u64::from(s), vec![s]));
        }
        let outbox = Outbox::new(16, 1 << 20);
        assert_eq!(p.resend(1, &outbox), 0, "the acknowledgement moved: wait");
        assert_eq!(p.unacked.iter().map(|(s, _)| *s).collect::<Vec<_>>(), vec![1, 2]);
        assert_eq!(p.resend(1, &outbox), 0, "not yet");
        p.ack_moved.1 = Instant::now().checked_sub(RESEND_AFTER + Duration::from_millis(1)).expect("an uptime of seconds");
        assert_eq!(p.resend(1, &outbox), 2);
        assert_eq!(outbox.len(), 2);
        p.ack_moved.1 = Instant::now().checked_sub(RESEND_AFTER + Duration::from_millis(1)).expect("an uptime of seconds");
        assert_eq!(p.resend(1, &outbox), 0, "not again while the outbox holds them");
        assert_eq!(p.resend(3, &outbox), 0);
        assert!(p.unacked.is_empty(), "all acknowledged");
    }
}
