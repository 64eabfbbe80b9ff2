//! One zenoh session of an actor ([`Link`]) and the tasks that use it: the
//! learner's liveliness, its info, the policy and control subscribers, the
//! outbox's sender and the episodes publisher. [`Link::open`] wires them,
//! one function each.
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use maxent_proto::msg::{Control, Hello, RunInfo};
use maxent_proto::{codec, Keys, Message};
use tokio::sync::mpsc::{UnboundedReceiver, UnboundedSender};
use tokio::task::JoinHandle;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use super::outbox::SENDER_IDLE;
use super::{ActorConfig, Shared};
use crate::inbound::{accept_control, accept_info, Refusals};

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Asks the learner's `info` queryable once; returns the first reply that
/// [`accept_info`] accepts (others are counted). Two different valid
/// replies mean a second answerer on the network: logged (use `--tls`).
async fn query_info(session: &zenoh::Session, keys: &Keys, sh: &Shared) -> Option<RunInfo> {
    let refused: &Refusals = &sh.stats.refused;
    // Every reply, unconsolidated: a second answerer must not silently replace the learner's.
    let replies = session
        .get(keys.info(&sh.id))
        .consolidation(zenoh::query::ConsolidationMode::None)
        .target(zenoh::query::QueryTarget::All)
        .timeout(Duration::from_secs(2))
        .await
        .ok()?;
    let mut chosen: Option<RunInfo> = None;
    loop {
        // Once one reply is accepted, wait only briefly for others (conflicts), not for the
        // timeout: 250 ms, so a second answerer on a loaded machine is still heard.
        let next = match chosen {
            None => replies.recv_async().await,
            Some(_) => match tokio::time::timeout(Duration::from_millis(250), replies.recv_async()).await {
                Ok(r) => r,
                Err(_) => break,
            },
        };
        let Ok(reply) = next else { break };
        let Ok(sample) = reply.result() else { continue };
        match sh.open(&sample.payload().to_bytes()).and_then(|body| accept_info(body, keys.run())) {
            Ok(i) => match &chosen {
                None => chosen = Some(i),
                Some(c) if *c != i => refused.count("info/conflicting", "info", &"two different valid info replies: is another process answering? (use --tls)"),
                Some(_) => {}
            },
            Err((code, detail)) => refused.count(code, "info", &detail),
        }
    }
    chosen
}

/// Whether a new control changes what the env loop does: the epoch (its
/// acknowledgement floor), warm-up, pause, or the window. Counters and other
/// actors' acknowledgements do not.
pub(super) fn control_moves_env_loop(old: &Control, new: &Control) -> bool {
    (old.epoch, old.warmup, old.paused, old.window) != (new.epoch, new.warmup, new.paused, new.window)
}

/// `zenoh::open` on a thread of its own (a client's open blocks its thread
/// until it connects or its connect timeout passes). If the returned future
/// is dropped, the thread finishes its try and closes what it opened.
async fn open_session(cfg: zenoh::Config) -> Result<zenoh::Session, String> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _ = tx.send(zenoh::Wait::wait(zenoh::open(cfg)).map_err(|e| e.to_string()));
        })
        .map_err(|e| format!("cannot start a thread: {e}"))?;
    rx.await.map_err(|_| "the zenoh open thread stopped".to_string())?
}

/// Whether a failed open is zenoh not reaching its endpoint (worth another
/// try) rather than a configuration error (which no retry mends).
fn is_connect_failure(e: &str) -> bool {
    e.contains("Unable to connect") || e.contains("Timeout") || e.contains("timed out") || e.contains("onnection refused")
}

/// Asks `policy/latest` once and offers every reply.
pub(super) async fn fetch_latest(session: &zenoh::Session, keys: &Keys, sh: &Shared) {
    let get = session.get(keys.policy_latest(&sh.id)).consolidation(zenoh::query::ConsolidationMode::None).target(zenoh::query::QueryTarget::All);
    // Long enough for a policy file over a slow WAN.
    if let Ok(replies) = get.timeout(Duration::from_secs(10)).await {
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                sh.offer(&sample.payload().to_bytes());
            }
        }
    }
}

/// Learns the learner's epoch from `info` (and, once the actor runs an env,
/// `env_id`, checks the learner still runs it); `None` when nobody answered.
async fn relearn(session: &zenoh::Session, keys: &Keys, sh: &Shared, env_id: Option<&str>) -> Option<RunInfo> {
    let i = query_info(session, keys, sh).await?;
    let known = sh.stats.learner_epoch.load(Ordering::Relaxed);
    if sh.verifier.is_some() && known != 0 && i.epoch < known {
        // A signed reply of an earlier learner process, replayed: epochs only move forward.
        sh.stats.refused.count("sig/replayed", "info", &format!("epoch {} is older than {known}", i.epoch));
        return None;
    }
    sh.hear();
    if env_id.is_some_and(|ours| ours != i.spec.id) {
        tracing::error!(env = %i.spec.id, ours = ?env_id, "the learner now runs another env; its weights will be refused");
    }
    let old = sh.stats.learner_epoch.swap(i.epoch, Ordering::Relaxed);
    if old != 0 && old != i.epoch {
        tracing::info!(epoch = i.epoch, old, "learner epoch changed (restarted learner)");
    }
    Some(i)
}

/// When to say that a wait goes on: at once, after 10 s, then every 30 s.
struct WaitNotes {
    since: Instant,
    next: Duration,
}

impl WaitNotes {
    fn new() -> WaitNotes {
        WaitNotes { since: Instant::now(), next: Duration::ZERO }
    }

    /// `Some(None)` the first time, `Some(Some(waited))` when another note is
    /// due, `None` in between.
    fn due(&mut self) -> Option<Option<Duration>> {
        let waited = self.since.elapsed();
        if waited < self.next {
            return None;
        }
        let first = self.next.is_zero();
        self.next = if first { Duration::from_secs(10) } else { waited + Duration::from_secs(30) };
        Some((!first).then_some(waited))
    }
}

/// One zenoh session and the tasks that use it. Dropping the tasks' handles
/// does not stop them: [`Link::close`] does.
pub(super) struct Link {
    pub(super) session: zenoh::Session,
    tasks: Vec<JoinHandle<()>>,
    /// Callback subscribers (policy, control): undeclared when dropped.
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Link {
    /// Opens a session, declares the actor's token, waits for the learner's
    /// `info` (the run's spec and the learner's epoch), then starts the tasks
    /// that move messages: liveliness of the learner, policy, control,
    /// outbox → transitions, episodes. Waits as long as the learner is away.
    /// `env_id`: the env this actor already runs (`None` on its first link).
    pub(super) async fn open(cfg: ActorConfig, keys: Keys, id: String, sh: Shared, env_id: Option<String>) -> anyhow::Result<(Link, RunInfo)> {
        let session = connect(&cfg).await?;
        let token = session.liveliness().declare_token(keys.alive(&id)).await.map_err(zerr)?;
        // Told when the learner is back (its token, or its control after a silence).
        let (back_tx, back_rx) = tokio::sync::mpsc::unbounded_channel::<()>();
        let mut tasks = vec![watch_learner(&session, &keys, token, sh.clone(), back_tx.clone()).await?];
        let info = wait_for_info(&session, &keys, &sh, env_id.as_deref(), &cfg.run).await;
        let env_id = env_id.unwrap_or_else(|| info.spec.id.clone());
        // Evaluators report on evaluations/<id> (only their certificates may), the others on episodes/<id>.
        let episodes_key = if cfg.eval { keys.evaluations(&id) } else { keys.episodes(&id) };
        let episodes_pub = session.declare_publisher(episodes_key).await.map_err(zerr)?;
        episodes_pub
            .put(codec::encode(&Message::Hello(Hello { actor_id: id.clone(), n_envs: cfg.envs as u32, eval: cfg.eval })))
            .await
            .map_err(zerr)?;
        let policy_sub = policy_subscriber(&session, &keys, sh.clone()).await?;
        fetch_latest(&session, &keys, &sh).await;
        tasks.push(on_learner_back(session.clone(), keys.clone(), sh.clone(), env_id, back_rx));
        let control_sub = control_subscriber(&session, &keys, id.clone(), sh.clone(), back_tx).await?;
        tasks.push(sender(&session, &keys, &id, sh.clone()).await?);
        tasks.push(episodes(episodes_pub, sh));
        Ok((Link { session, tasks, _subscribers: vec![policy_sub, control_sub] }, info))
    }

    /// Stops the tasks (undeclaring the actor's token) and closes the session.
    pub(super) async fn close(self) {
        for t in &self.tasks {
            t.abort();
        }
        for t in self.tasks {
            let _ = t.await;
        }
        // A half-dead transport must not hold the actor: bounded.
        let _ = tokio::time::timeout(Duration::from_secs(2), self.session.close()).await;
    }
}


/// Opens the zenoh session. A zenoh client's open returns only once it has
/// reached its endpoint, and blocks the thread it runs on while it tries
/// (each try bounded by the client connect timeout): it runs on a thread of
/// its own, so a shutdown is heard at once. A client retries while its
/// endpoint cannot be reached, and says so (once, then backing off).
async fn connect(cfg: &ActorConfig) -> anyhow::Result<zenoh::Session> {
    let client = cfg.zenoh.get_json("mode").is_ok_and(|m| m.contains("client"));
    let mut wait = WaitNotes::new();
    loop {
        let attempt = open_session(cfg.zenoh.clone());
        tokio::pin!(attempt);
        let r = loop {
            tokio::select! {
                r = &mut attempt => break r,
                _ = tokio::time::sleep(Duration::from_millis(500)), if client => {
                    if let Some(waited) = wait.due() {
                        match waited {
                            None => tracing::info!(run = %cfg.run, "waiting for the learner (connecting to its endpoint)"),
                            Some(w) => tracing::info!(run = %cfg.run, waited_s = w.as_secs(), "still waiting for the learner (connecting to its endpoint)"),
                        }
                    }
                }
            }
        };
        match r {
            Ok(s) => return Ok(s),
            Err(e) if client && is_connect_failure(&e) => {
                tracing::debug!("zenoh open: {e}; trying again");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => return Err(anyhow::anyhow!("zenoh open: {e}")),
        }
    }
}

/// Is the learner there? Follows its liveliness token; holds the actor's
/// own token (undeclared when the task stops).
async fn watch_learner(session: &zenoh::Session, keys: &Keys, token: zenoh::liveliness::LivelinessToken, sh: Shared, back: UnboundedSender<()>) -> anyhow::Result<JoinHandle<()>> {
    let learner_sub = session.liveliness().declare_subscriber(keys.alive_learner()).history(true).await.map_err(zerr)?;
    Ok(tokio::spawn(async move {
        let _token = token;
        while let Ok(s) = learner_sub.recv_async().await {
            let up = s.kind() == SampleKind::Put;
            sh.learner_alive.store(up, Ordering::Relaxed);
            tracing::info!(learner_alive = up, "learner liveliness");
            if up {
                sh.outbox.wake_sender();
                sh.hear();
                let _ = back.send(());
            }
        }
    }))
}

/// The run's env spec and the learner's epoch, from the learner: waits as long as it is away.
async fn wait_for_info(session: &zenoh::Session, keys: &Keys, sh: &Shared, env_id: Option<&str>, run: &str) -> RunInfo {
    let mut wait = WaitNotes::new();
    loop {
        if let Some(i) = relearn(session, keys, sh, env_id).await {
            return i;
        }
        if let Some(waited) = wait.due() {
            match waited {
                None => tracing::info!(run = %run, "waiting for the learner"),
                Some(w) => tracing::info!(run = %run, waited_s = w.as_secs(), "still waiting for the learner"),
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// Newest weights of the learner's epoch: the broadcast subscriber offers
/// each to the slot, which keeps only the newest version; the env loop's
/// `PolicyGate` checks the file before anything is applied. Policy files are
/// bounded by the codec's limit; the slot holds one. The callback runs on
/// zenoh's receiving thread: no task is woken per broadcast (with 64 actors
/// on a host, each wake-up is one more process switch before the last actor
/// has the weights).
async fn policy_subscriber(session: &zenoh::Session, keys: &Keys, sh: Shared) -> anyhow::Result<zenoh::pubsub::Subscriber<()>> {
    session.declare_subscriber(keys.policy()).callback(move |sample| sh.offer(&sample.payload().to_bytes())).await.map_err(zerr)
}

/// When the learner comes back: learn its epoch again (until it answers or
/// goes away again: never stay on an old epoch), then ask for its latest weights.
fn on_learner_back(session: zenoh::Session, keys: Keys, sh: Shared, env_id: String, mut back: UnboundedReceiver<()>) -> JoinHandle<()> {
    tokio::spawn(async move {
        while back.recv().await.is_some() {
            while sh.learner_alive.load(Ordering::Relaxed) {
                tokio::time::sleep(Duration::from_millis(200)).await;
                if relearn(&session, &keys, &sh, Some(&env_id)).await.is_some() {
                    break;
                }
            }
            fetch_latest(&session, &keys, &sh).await;
        }
    })
}

/// Control (warm-up, pause, acknowledgements), of the learner's epoch only,
/// on zenoh's receiving thread (decoding a control is microseconds).
async fn control_subscriber(session: &zenoh::Session, keys: &Keys, id: String, sh: Shared, back: UnboundedSender<()>) -> anyhow::Result<zenoh::pubsub::Subscriber<()>> {
    let mut other_epoch = 0u32;
    session
        .declare_subscriber(keys.control())
        .callback_mut(move |sample| match sh.open(&sample.payload().to_bytes()).and_then(|body| accept_control(body, sh.stats.learner_epoch.load(Ordering::Relaxed))) {
            Ok(c) if !sh.fresh_control(&c) => sh.stats.refused.count("sig/replayed", "control", &"older than the newest control"),
            Ok(c) => {
                other_epoch = 0;
                on_control(&sh, &id, c, &back);
            }
            Err((code, detail)) => {
                sh.stats.refused.count(code, "control", &detail);
                // Controls of another epoch keep coming (the learner restarted
                // and its token's return was missed): learn the epoch again.
                other_epoch += u32::from(code == "epoch/other");
                if other_epoch >= 10 {
                    other_epoch = 0;
                    let _ = back.send(());
                }
            }
        })
        .await
        .map_err(zerr)
}

/// An accepted control: this actor's acknowledgement, the env loop's
/// control (woken only for what it acts on), and proof of the learner's life.
fn on_control(sh: &Shared, id: &str, mut c: Control, back: &UnboundedSender<()>) {
    sh.hear();
    // Only this actor's acknowledgement is kept (the env loop reads the control every step).
    let acked = c.acks.iter().find(|a| a.actor_id == id).is_some_and(|a| {
        let i = sh.stats.acked_incarnation.swap(a.incarnation, Ordering::Relaxed);
        let n = sh.stats.acked_next_seq.swap(a.next_seq, Ordering::Relaxed);
        (i, n) != (a.incarnation, a.next_seq)
    });
    c.acks = Vec::new();
    // The learner sends the control every 50 ms while anyone's acknowledgement moves.
    let changed = {
        let mut slot = sh.control.lock().unwrap_or_else(|e| e.into_inner());
        let changed = control_moves_env_loop(&slot, &c);
        *slot = c;
        changed
    };
    if changed || acked {
        sh.wake.notify();
    }
    // The learner's control (every 200 ms) is proof of life too: after a
    // partition a zenoh client may get its subscriptions back without the
    // learner's liveliness token being replayed to it.
    if !sh.learner_alive.swap(true, Ordering::Relaxed) {
        sh.outbox.wake_sender();
        tracing::info!("learner heard again (its control): sending resumes");
        let _ = back.send(());
    }
}

/// Outbox -> learner, only while the learner is alive.
async fn sender(session: &zenoh::Session, keys: &Keys, id: &str, sh: Shared) -> anyhow::Result<JoinHandle<()>> {
    let tx_pub = session.declare_publisher(keys.transitions(id)).congestion_control(CongestionControl::Block).await.map_err(zerr)?;
    Ok(tokio::spawn(async move {
        loop {
            if sh.learner_alive.load(Ordering::Relaxed) {
                if let Some(b) = sh.outbox.pop() {
                    sh.wake.notify(); // an env loop waiting on a full outbox
                    if tx_pub.put(b).await.is_ok() {
                        sh.stats.batches_sent.fetch_add(1, Ordering::Relaxed);
                    }
                    continue;
                }
            }
            // Until the env loop queues a batch, or SENDER_IDLE (a learner
            // that came back wakes the sender at once).
            sh.outbox.wait_push(SENDER_IDLE).await;
        }
    }))
}

/// Episode results -> learner.
fn episodes(episodes_pub: zenoh::pubsub::Publisher<'static>, sh: Shared) -> JoinHandle<()> {
    tokio::spawn(async move {
        let mut rx = sh.episodes.lock().await;
        while let Some(e) = rx.recv().await {
            let _ = episodes_pub.put(codec::encode(&Message::Episode(e))).await;
        }
    })
}
