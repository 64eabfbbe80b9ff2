//! Flow control: the acknowledgements ([`Acks`]) and the control message
//! (warm-up, pause, the per-actor window) that carries them to the actors.
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use maxent_proto::msg::Control;
use maxent_proto::{codec, Keys, Message};
use tokio::sync::watch;

use super::tasks::zerr;

/// The flow-control acknowledgements the control message carries
/// ([`Control::acks`]): per actor id, its newest incarnation and the next
/// sequence number the ingest gate expects from it.
#[derive(Debug, Default)]
pub struct Acks {
    map: Mutex<HashMap<String, Ack>>,
    /// Set when an entry moved since the last control message.
    dirty: AtomicBool,
    clock: AtomicU64,
}

/// One actor's acknowledgement.
#[derive(Debug, Clone, Copy)]
struct Ack {
    incarnation: u64,
    next_seq: u64,
    /// Order of the last admission (the least recent is evicted first).
    order: u64,
    /// When its last batch was admitted.
    at: Instant,
}

/// An actor counts in the flow-control window's share while it has
/// delivered a batch this recently (a liveliness token alone does not count:
/// a thousand tokens would leave each real actor one transition in flight).
pub const DELIVERING_WITHIN: Duration = Duration::from_secs(10);

/// At most this many actors are acknowledged (the least recently heard are
/// forgotten; an actor whose liveliness goes is forgotten at once). As the
/// ingest gate's default `--max-actors`.
pub const MAX_ACKS: usize = 1024;

/// How often the control message goes out while acknowledgements move, besides on change and every 200 ms.
pub const ACK_PERIOD: Duration = Duration::from_millis(50);

impl Acks {
    /// Batch `seq` of `actor`'s `incarnation` was admitted (a gap before it counted lost).
    pub fn record(&self, actor: &str, incarnation: u64, seq: u64) {
        let t = self.clock.fetch_add(1, Ordering::Relaxed);
        let mut m = self.map.lock().unwrap_or_else(|e| e.into_inner());
        let entry = Ack { incarnation, next_seq: seq.saturating_add(1), order: t, at: Instant::now() };
        match m.get_mut(actor) {
            Some(e) if e.incarnation > incarnation => return,
            Some(e) => *e = entry,
            None => {
                if m.len() >= MAX_ACKS {
                    if let Some(oldest) = m.iter().min_by_key(|(_, v)| v.order).map(|(k, _)| k.clone()) {
                        m.remove(&oldest);
                    }
                }
                m.insert(actor.to_string(), entry);
            }
        }
        self.dirty.store(true, Ordering::Relaxed);
    }

    /// Forgets `actor` (its liveliness went: the control no longer carries it).
    pub fn forget(&self, actor: &str) {
        if self.map.lock().unwrap_or_else(|e| e.into_inner()).remove(actor).is_some() {
            self.dirty.store(true, Ordering::Relaxed);
        }
    }

    /// Every entry, by actor id.
    pub fn snapshot(&self) -> Vec<maxent_proto::msg::Ack> {
        let m = self.map.lock().unwrap_or_else(|e| e.into_inner());
        let mut v: Vec<_> = m.iter().map(|(id, a)| maxent_proto::msg::Ack { actor_id: id.clone(), incarnation: a.incarnation, next_seq: a.next_seq }).collect();
        v.sort_by(|a, b| a.actor_id.cmp(&b.actor_id));
        v
    }

    /// Actors whose last batch was admitted within `within`: the ones the window is shared among.
    pub fn delivering(&self, within: Duration) -> usize {
        self.map.lock().unwrap_or_else(|e| e.into_inner()).values().filter(|a| a.at.elapsed() <= within).count()
    }
}

/// How much each actor may send ahead of the acknowledgements.
#[derive(Debug, Clone, Copy)]
pub struct Window {
    /// The rate limiter's allowed drift, updates.
    pub error_buffer: f64,
    /// The rate limiter's samples per insert, updates per transition.
    pub updates_per_insert: f64,
}

impl Window {
    /// The error buffer (updates) in transitions, shared among the `alive`
    /// actors (those delivering: [`Acks::delivering`]); no advice in the warm-up (the rate limiter does not pause
    /// then, and random transitions beyond it are discarded anyway).
    pub fn per_actor(&self, warmup: bool, alive: usize) -> u64 {
        if warmup {
            return 0;
        }
        (self.error_buffer / self.updates_per_insert.max(1e-9) / alive.max(1) as f64).clamp(1.0, 1e12) as u64
    }
}

/// The control publisher: on change, every [`ACK_PERIOD`] while
/// acknowledgements move, and every 200 ms (so late joiners learn the state).
pub(super) async fn control(session: &zenoh::Session, keys: &Keys, mut crx: watch::Receiver<Control>, acks: Arc<Acks>, window: Window, signer: Option<Arc<maxent_proto::sign::Signer>>) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let control_pub = session.declare_publisher(keys.control()).await.map_err(zerr)?;
    Ok(tokio::spawn(async move {
        'publish: loop {
            let mut c = crx.borrow_and_update().clone();
            acks.dirty.store(false, Ordering::Relaxed);
            c.acks = acks.snapshot();
            c.window = window.per_actor(c.warmup, acks.delivering(DELIVERING_WITHIN));
            let bytes = codec::encode(&Message::Control(c));
            let _ = control_pub.put(match &signer {
                Some(s) => s.sign(bytes),
                None => bytes,
            })
            .await;
            let sent = Instant::now();
            loop {
                tokio::select! {
                    r = crx.changed() => if r.is_err() { break 'publish } else { continue 'publish },
                    _ = tokio::time::sleep(ACK_PERIOD) => {
                        if acks.dirty.load(Ordering::Relaxed) || sent.elapsed() >= Duration::from_millis(200) {
                            continue 'publish;
                        }
                    }
                }
            }
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acks_follow_each_actors_newest_incarnation_and_stay_bounded() {
        let a = Acks::default();
        a.record("a1", 10, 0);
        a.record("a1", 10, 4);
        a.record("a2", 7, 2);
        assert!(a.dirty.load(Ordering::Relaxed));
        assert_eq!(a.delivering(DELIVERING_WITHIN), 2, "two actors delivered just now");
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(a.delivering(Duration::from_millis(10)), 0, "nobody delivered in the last 10 ms");
        let v = a.snapshot();
        assert_eq!(v.len(), 2);
        assert_eq!((v[0].actor_id.as_str(), v[0].incarnation, v[0].next_seq), ("a1", 10, 5));
        assert_eq!((v[1].actor_id.as_str(), v[1].incarnation, v[1].next_seq), ("a2", 7, 3));
        a.record("a1", 9, 100);
        assert_eq!(a.snapshot()[0].next_seq, 5, "an older incarnation is ignored");
        a.record("a1", 11, 0);
        assert_eq!((a.snapshot()[0].incarnation, a.snapshot()[0].next_seq), (11, 1), "a restarted actor starts over");
        for i in 0..MAX_ACKS + 10 {
            a.record(&format!("x{i}"), 1, 0);
        }
        let v = a.snapshot();
        assert_eq!(v.len(), MAX_ACKS);
        assert!(!v.iter().any(|x| x.actor_id == "a2"), "the least recently heard are forgotten first");
        assert!(v.iter().any(|x| x.actor_id == format!("x{}", MAX_ACKS + 9)));
    }

    /// Random-action transitions (policy version 0) that arrive after
    /// `--start-steps` are in the buffer (warm-up that was in flight) are
    /// discarded and counted: they neither fill the buffer nor make the
    /// rate limiter owe updates and pause the actors; policy transitions
    /// count as before.

    #[test]
    fn the_window_shares_the_error_buffer_among_live_actors() {
        let w = Window { error_buffer: 100.0, updates_per_insert: 0.5 };
        assert_eq!(w.per_actor(true, 2), 0, "no advice in the warm-up");
        assert_eq!(w.per_actor(false, 0), 200);
        assert_eq!(w.per_actor(false, 4), 50);
        assert_eq!(w.per_actor(false, 1_000_000), 1, "at least one transition");
    }
}
