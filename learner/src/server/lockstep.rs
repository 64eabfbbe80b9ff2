//! A lockstep run's order (`learner --lockstep`): the batches of tick `t`
//! (one per actor, `seq` = `t`) are held until every actor's is in, then
//! handed over in actor order; what the network did (delays, which actor
//! came first, a slow one) changes when a tick goes in, never what goes in.
//! A missing batch stalls the run until its actor resends it (a lockstep
//! actor resends what it has no acknowledgement for after 2 s; one that
//! arrives again is dropped): [`Assembler::waiting_on`] names whose.
use std::collections::VecDeque;

use maxent_proto::msg::{Lockstep, TransitionBatch};

/// Batches one actor may have held ahead of the run's tick (its flow
/// control keeps an honest actor within `--max-unacked`).
pub const MAX_AHEAD: usize = 1024;

/// Why a batch is refused (each stalls the run: the tick cannot be made without it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// Not one of the schedule's actors.
    NotInSchedule,
    /// Another incarnation than the one the run started with (the actor restarted: its envs are not the run's).
    Restarted,
    /// A sequence number other than the next tick this actor owes.
    OutOfOrder { expected: u64, got: u64 },
    /// More than [`MAX_AHEAD`] batches ahead of the run.
    TooFarAhead,
    /// A transition from an env the actor does not have.
    EnvIndex,
    /// A batch the assembler has (held or inserted): a resend; dropped, not an error.
    Duplicate,
}

impl Refusal {
    /// The refusal counter's code.
    pub fn code(&self) -> &'static str {
        match self {
            Refusal::NotInSchedule => "lockstep/not_in_schedule",
            Refusal::Restarted => "lockstep/restarted",
            Refusal::OutOfOrder { .. } => "lockstep/out_of_order",
            Refusal::TooFarAhead => "lockstep/too_far_ahead",
            Refusal::EnvIndex => "lockstep/env_index",
            Refusal::Duplicate => "lockstep/duplicate",
        }
    }
}

/// The batches held for the ticks to come, one queue per actor.
#[derive(Debug)]
pub struct Assembler {
    schedule: Lockstep,
    /// The next tick to hand over.
    tick: u64,
    held: Vec<VecDeque<TransitionBatch>>,
    incarnation: Vec<Option<u64>>,
}

impl Assembler {
    /// An assembler at the schedule's start tick (0, or a resumed checkpoint's).
    pub fn new(schedule: Lockstep) -> Assembler {
        let n = schedule.actors.len();
        let tick = schedule.start_tick;
        Assembler { schedule, tick, held: vec![VecDeque::new(); n], incarnation: vec![None; n] }
    }

    /// The next tick to hand over.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Envs of the whole run (actors x envs each).
    pub fn total_envs(&self) -> u64 {
        self.schedule.actors.len() as u64 * u64::from(self.schedule.envs)
    }

    /// The weight-sync period, in ticks.
    pub fn sync_ticks(&self) -> u64 {
        self.schedule.sync_ticks.max(1)
    }

    /// Holds `b` for its tick; refused (and dropped) if it cannot be the
    /// next batch its actor owes.
    pub fn push(&mut self, b: TransitionBatch) -> Result<(), (Refusal, TransitionBatch)> {
        let Some(a) = self.schedule.actors.iter().position(|x| *x == b.actor_id) else { return Err((Refusal::NotInSchedule, b)) };
        if *self.incarnation[a].get_or_insert(b.incarnation) != b.incarnation {
            return Err((Refusal::Restarted, b));
        }
        let expected = self.tick + self.held[a].len() as u64;
        if b.seq < expected {
            return Err((Refusal::Duplicate, b));
        }
        if b.seq != expected {
            return Err((Refusal::OutOfOrder { expected, got: b.seq }, b));
        }
        if self.held[a].len() >= MAX_AHEAD {
            return Err((Refusal::TooFarAhead, b));
        }
        if b.env_index.iter().any(|&e| u32::from(e) >= self.schedule.envs) {
            return Err((Refusal::EnvIndex, b));
        }
        self.held[a].push_back(b);
        Ok(())
    }

    /// The next tick's batches in actor order, with the global index of
    /// each actor's first env, once every actor's is in.
    pub fn pop_ready(&mut self) -> Option<(u64, Vec<(u64, TransitionBatch)>)> {
        if self.held.iter().any(VecDeque::is_empty) {
            return None;
        }
        let e = u64::from(self.schedule.envs);
        let batches = self.held.iter_mut().enumerate().filter_map(|(a, q)| q.pop_front().map(|b| (a as u64 * e, b))).collect();
        let tick = self.tick;
        self.tick += 1;
        Some((tick, batches))
    }

    /// The actors whose batch of the next tick has not come.
    pub fn waiting_on(&self) -> Vec<String> {
        self.held.iter().zip(&self.schedule.actors).filter(|(q, _)| q.is_empty()).map(|(_, id)| id.clone()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(id: &str, seq: u64, incarnation: u64) -> TransitionBatch {
        let mut b = TransitionBatch::empty(id.into(), 0);
        (b.seq, b.incarnation) = (seq, incarnation);
        b.rewards.push(seq as f32);
        b.env_index.push(1);
        b
    }

    fn schedule() -> Lockstep {
        Lockstep { actors: vec!["a1".into(), "a2".into()], envs: 2, sync_ticks: 1, start_steps: 0, checkpoint_ticks: 0, start_tick: 0, states: vec![] }
    }

    #[test]
    fn ticks_go_in_actor_order_whatever_order_they_arrive_in() {
        let mut asm = Assembler::new(schedule());
        // a2 runs two ticks ahead of a1; nothing goes in until a1's tick 0 arrives.
        asm.push(batch("a2", 0, 9)).unwrap();
        asm.push(batch("a2", 1, 9)).unwrap();
        assert!(asm.pop_ready().is_none());
        assert_eq!(asm.waiting_on(), vec!["a1".to_string()]);
        asm.push(batch("a1", 0, 5)).unwrap();
        let (tick, got) = asm.pop_ready().unwrap();
        assert_eq!(tick, 0);
        assert_eq!(got.iter().map(|(g, b)| (*g, b.actor_id.as_str())).collect::<Vec<_>>(), vec![(0, "a1"), (2, "a2")]);
        assert!(asm.pop_ready().is_none(), "a1's tick 1 is not in");
        asm.push(batch("a1", 1, 5)).unwrap();
        assert_eq!(asm.pop_ready().unwrap().0, 1);
        assert_eq!(asm.tick(), 2);
    }

    #[test]
    fn what_cannot_be_the_next_batch_is_refused() {
        let mut asm = Assembler::new(schedule());
        assert_eq!(asm.push(batch("a3", 0, 1)).unwrap_err().0, Refusal::NotInSchedule);
        asm.push(batch("a1", 0, 5)).unwrap();
        assert_eq!(asm.push(batch("a1", 2, 5)).unwrap_err().0, Refusal::OutOfOrder { expected: 1, got: 2 });
        assert_eq!(asm.push(batch("a1", 0, 5)).unwrap_err().0, Refusal::Duplicate, "a resend of a batch it has");
        assert_eq!(asm.push(batch("a1", 1, 6)).unwrap_err().0, Refusal::Restarted, "a restarted actor's envs are not the run's");
        let mut far = batch("a2", 0, 1);
        far.env_index[0] = 2;
        assert_eq!(asm.push(far).unwrap_err().0, Refusal::EnvIndex);
        for seq in 1..=MAX_AHEAD as u64 - 1 {
            asm.push(batch("a1", seq, 5)).unwrap();
        }
        assert_eq!(asm.push(batch("a1", MAX_AHEAD as u64, 5)).unwrap_err().0, Refusal::TooFarAhead);
    }
}
