//! The outbox: encoded batches waiting for the sender (bounded in count and bytes).
use std::collections::VecDeque;
use std::sync::Mutex;
use std::time::Duration;

/// Batches waiting in the outbox beyond which an actor whose learner is
/// there stops stepping until the sender catches up (backpressure).
pub const OUTBOX_HIGH_WATER: usize = 4;

/// The longest the outbox's sender sleeps with nothing pushed. It wakes at
/// once on a push and when the learner is heard again
/// ([`Outbox::wake_sender`]); this is only a safety net. (At 50 ms it woke
/// each idle actor 20 times a second.)
pub const SENDER_IDLE: Duration = Duration::from_secs(1);

/// A bounded outbox of encoded batches, bounded in count and in bytes: the
/// oldest are dropped (and counted) to make room. Its sender sleeps until a
/// batch is pushed ([`Outbox::wait_push`]) rather than polling: a sender
/// polling every 2 ms woke each actor ~350 times a second, 0.36 of a core
/// for 64 mostly paused actors on the learner's 2-core host.
#[derive(Debug)]
pub struct Outbox {
    queue: Mutex<(VecDeque<Vec<u8>>, usize)>,
    capacity: usize,
    max_bytes: usize,
    pushed: tokio::sync::Notify,
}

impl Outbox {
    pub fn new(capacity: usize, max_bytes: usize) -> Outbox {
        Outbox { queue: Mutex::new((VecDeque::new(), 0)), capacity: capacity.max(1), max_bytes, pushed: tokio::sync::Notify::new() }
    }
    /// Waits until a payload is pushed, or `timeout`. A push since the last
    /// wait returns at once (it left a permit), so none is missed between a
    /// `pop` that found nothing and this wait.
    pub async fn wait_push(&self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, self.pushed.notified()).await;
    }
    /// Wakes the sender without a push (the learner is back: what is queued
    /// can go). Like a push, it leaves a permit if the sender is not waiting.
    pub fn wake_sender(&self) {
        self.pushed.notify_one();
    }
    /// Queues a payload; returns how many old ones were dropped to make room.
    pub fn push(&self, b: Vec<u8>) -> usize {
        let mut g = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        let (q, bytes) = &mut *g;
        let mut dropped = 0;
        while !q.is_empty() && (q.len() >= self.capacity || *bytes + b.len() > self.max_bytes) {
            if let Some(old) = q.pop_front() {
                *bytes -= old.len();
                dropped += 1;
            }
        }
        *bytes += b.len();
        q.push_back(b);
        drop(g);
        self.pushed.notify_one();
        dropped
    }
    pub fn pop(&self) -> Option<Vec<u8>> {
        let mut g = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        let b = g.0.pop_front()?;
        g.1 -= b.len();
        Some(b)
    }
    pub fn len(&self) -> usize {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).0.len()
    }
    /// Bytes queued.
    pub fn bytes(&self) -> usize {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).1
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
