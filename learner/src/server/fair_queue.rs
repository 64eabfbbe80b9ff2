//! Fair shares of the learner's insert budget among actor ids: admitted
//! batches wait here, one queue per id, until the rate limiter lets the
//! learner insert, and leave in self-clocked fair queueing order, counted in
//! transitions (Golestani, "A self-clocked fair queueing scheme for
//! broadband applications", INFOCOM 1994): each batch gets the finish tag
//! `max(virtual clock, its id's previous tag) + its length`, the smallest
//! tag goes first, and the virtual clock is the tag last served. Ids with
//! batches waiting get equal transitions, and an id that sends less than its
//! share (an actor held by its flow-control window) is served as soon as it
//! sends. An id that sends faster than the learner consumes fills its own
//! queue and loses what does not fit (`rate/share`): one identity's flood
//! cannot delay another's admission, and nothing the flood does pauses the
//! honest actors (a batch is acknowledged when inserted, so the window, not
//! a pause, holds each actor back).
use std::collections::{HashMap, VecDeque};

use maxent_proto::msg::TransitionBatch;

/// One id's waiting batches, with their finish tags and ingest-budget bytes.
#[derive(Debug, Default)]
struct IdQueue {
    batches: VecDeque<(u64, TransitionBatch, usize)>,
    /// Transitions waiting.
    waiting: u64,
    /// The finish tag of its newest batch.
    last_tag: u64,
}

/// Per-id queues served in finish-tag order.
#[derive(Debug)]
pub struct FairQueue {
    queues: HashMap<String, IdQueue>,
    /// The finish tag of the batch served last, in transitions.
    clock: u64,
    /// Transitions one id may have waiting.
    cap: u64,
    queued: u64,
}

impl FairQueue {
    /// `cap`: transitions one id may have waiting (more is refused).
    pub fn new(cap: u64) -> FairQueue {
        FairQueue { queues: HashMap::new(), clock: 0, cap: cap.max(1), queued: 0 }
    }

    /// Queues `batch` behind its id's earlier ones, or gives it back when
    /// the id already has `cap` transitions waiting.
    pub fn push(&mut self, batch: TransitionBatch, bytes: usize) -> Result<(), (TransitionBatch, usize)> {
        let n = batch.len() as u64;
        let q = self.queues.entry(batch.actor_id.clone()).or_default();
        if q.waiting > 0 && q.waiting + n > self.cap {
            return Err((batch, bytes));
        }
        // An id with nothing waiting starts at the clock: idle time earns no credit.
        let tag = q.last_tag.max(self.clock).saturating_add(n.max(1));
        q.last_tag = tag;
        q.waiting += n;
        q.batches.push_back((tag, batch, bytes));
        self.queued += n;
        Ok(())
    }

    /// The waiting batch with the smallest finish tag.
    pub fn pop(&mut self) -> Option<(TransitionBatch, usize)> {
        let id = self.queues.iter().filter_map(|(id, q)| q.batches.front().map(|b| (b.0, id))).min()?.1.clone();
        let q = self.queues.get_mut(&id)?;
        let (tag, batch, bytes) = q.batches.pop_front()?;
        q.waiting -= batch.len() as u64;
        self.queued -= batch.len() as u64;
        self.clock = tag;
        if q.batches.is_empty() {
            // Its last tag is the clock now: nothing to remember.
            self.queues.remove(&id);
        }
        Some((batch, bytes))
    }

    /// Transitions waiting, all ids together.
    pub fn queued(&self) -> u64 {
        self.queued
    }

    /// Ids with batches waiting.
    #[cfg(test)]
    pub fn ids(&self) -> usize {
        self.queues.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(id: &str, seq: u64, n: usize) -> TransitionBatch {
        let mut b = TransitionBatch::empty(id.to_string(), 1);
        b.seq = seq;
        for _ in 0..n {
            b.obs.push(0.0);
            b.actions.push(0.0);
            b.rewards.push(0.0);
            b.next_obs.push(0.0);
            b.terminated.push(false);
            b.truncated.push(false);
            b.env_index.push(0);
            b.episode_step.push(0);
        }
        b
    }

    #[test]
    fn a_flooding_id_gets_its_share_and_no_more() {
        // The flooder queued 40 batches of 256 before the honest actor's 64s arrived.
        let mut q = FairQueue::new(1_000_000);
        for s in 0..40 {
            q.push(batch("flood", s, 256), 0).unwrap();
        }
        for s in 0..10 {
            q.push(batch("honest", s, 64), 0).unwrap();
        }
        let mut served: HashMap<String, u64> = HashMap::new();
        let mut total = 0;
        while total < 2 * 640 {
            let (b, _) = q.pop().unwrap();
            total += b.len() as u64;
            *served.entry(b.actor_id).or_default() += b.len() as u64;
        }
        // Equal shares in transitions, within one flood batch.
        let (h, f) = (served["honest"], served["flood"]);
        assert!(h >= 640 - 256 && f <= 640 + 256, "honest {h} flood {f}");
        // Within an id, order is kept.
        let mut last = None;
        while let Some((b, _)) = q.pop() {
            if b.actor_id == "flood" {
                assert!(last.is_none_or(|l| b.seq > l));
                last = Some(b.seq);
            }
        }
        assert_eq!(q.queued(), 0);
        assert_eq!(q.ids(), 0);
    }

    #[test]
    fn an_id_over_its_cap_is_refused_and_the_others_are_not() {
        let mut q = FairQueue::new(512);
        q.push(batch("flood", 0, 256), 1).unwrap();
        q.push(batch("flood", 1, 256), 1).unwrap();
        let refused = q.push(batch("flood", 2, 256), 7).unwrap_err();
        assert_eq!((refused.0.seq, refused.1), (2, 7));
        q.push(batch("honest", 0, 256), 1).unwrap();
        assert_eq!(q.queued(), 768);
        // One batch larger than the cap still passes when the id has nothing waiting.
        let mut q = FairQueue::new(10);
        q.push(batch("a", 0, 64), 0).unwrap();
        assert!(q.push(batch("a", 1, 1), 0).is_err());
    }

    #[test]
    fn an_id_with_little_waiting_still_gets_half() {
        // The honest id keeps 8 transitions in flight; the learner takes 8 a round.
        let mut q = FairQueue::new(1_000_000);
        let (mut h_seq, mut f_seq, mut honest, mut flood) = (0, 0, 0, 0);
        let mut h_waiting = 0;
        for _ in 0..500 {
            for _ in 0..4 {
                q.push(batch("flood", f_seq, 16), 0).unwrap();
                f_seq += 1;
            }
            while h_waiting < 2 {
                q.push(batch("honest", h_seq, 4), 0).unwrap();
                h_seq += 1;
                h_waiting += 1;
            }
            let mut taken = 0;
            while taken < 8 {
                let (b, _) = q.pop().unwrap();
                taken += b.len();
                if b.actor_id == "honest" {
                    honest += b.len();
                    h_waiting -= 1;
                } else {
                    flood += b.len();
                }
            }
        }
        assert!(honest * 10 >= flood * 9 && flood * 10 >= honest * 9, "honest {honest} flood {flood}");
    }

    #[test]
    fn a_lone_id_is_served_in_order() {
        let mut q = FairQueue::new(10_000);
        for s in 0..5 {
            q.push(batch("a", s, 100), 0).unwrap();
        }
        let seqs: Vec<u64> = std::iter::from_fn(|| q.pop()).map(|(b, _)| b.seq).collect();
        assert_eq!(seqs, vec![0, 1, 2, 3, 4]);
    }
}
