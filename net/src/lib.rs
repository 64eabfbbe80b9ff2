//! What both maxent binaries need of the network and of the process: the
//! `maxent-net` crate, below `actor` and `learner` (neither imports the other).
//!
//! # Layout
//! - this file: zenoh's command-line shape ([`ZenohArgs`]: `--mode`,
//!   `--listen`, `--connect`, `--config`, `--multicast-scouting`, `--tls`),
//!   turned into a `zenoh::Config` with `TryFrom`; `--tls` (mutual TLS and
//!   the learner's access control, [`learner_acl`], built from
//!   [`maxent_proto::Keys`]); the certificate names of the roles;
//! - [`signals`]: SIGINT/SIGTERM as a flag and as a shutdown future;
//! - [`logging`]: the tracing subscriber both `main.rs` start.
//!
//! Multicast scouting is off unless asked for; zenoh's largest message is
//! the codec's limit.
//!
//! With `--tls DIR` (the files `learner certs --out DIR` makes) a session
//! speaks TLS only, with mutual authentication: the learner
//! ([`secure_learner`]) listens with `learner.pem` and admits only clients
//! whose certificate the run's CA signed, and its zenoh access control
//! ([`learner_acl`]) lets each certificate's common name do only what its
//! role does; an actor ([`secure_actor`]) is a zenoh client presenting
//! `actor.pem` (or `actor-<id>.pem`) and trusting only the run's CA; a
//! site router ([`secure_router`], `learner router`) between a site's
//! actors and the learner presents `router.pem` on both sides and applies
//! the learner's access control to the actors behind it.
pub mod expiry;
pub mod logging;
pub mod refusals;
pub mod signals;

pub use refusals::Refusals;

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use maxent_proto::Keys;

/// zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    Peer,
    Client,
    Router,
}

/// The zenoh options of a maxent process.
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// Session mode (default: peer for the learner, client for an actor and
    /// router for `learner router`; with --tls an actor is always a client).
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Endpoints to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(short = 'l', long = "listen")]
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. tcp/learner:7447 (repeatable).
    #[arg(short = 'e', long = "connect")]
    pub connect: Vec<String>,
    /// A zenoh JSON5 configuration file (the flags above override it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Enable multicast scouting (off by default: endpoints are explicit).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Mutual TLS with the credentials in this directory (made by `learner certs --out DIR`):
    /// endpoints must be tls/..., and the learner enforces access control by certificate.
    #[arg(long, env = "MAXENT_TLS")]
    pub tls: Option<PathBuf>,
    /// Allow listening with plain zenoh (no --tls) on an endpoint beyond
    /// loopback: anyone who reaches it can join the run and steer its actors.
    #[arg(long)]
    pub insecure: bool,
    /// Most zenoh sessions at once (actors, routers, tools), sessions; beyond
    /// it a new session is refused. Handshakes in progress are bounded too
    /// ([`MAX_PENDING_HANDSHAKES`]). A `--config` file's own values are kept.
    #[arg(long, default_value_t = DEFAULT_MAX_SESSIONS)]
    pub max_sessions: usize,
}

/// `--max-sessions`' default (zenoh's own is 1000).
pub const DEFAULT_MAX_SESSIONS: usize = 256;

/// The flags' defaults (as when none is given).
impl Default for ZenohArgs {
    fn default() -> ZenohArgs {
        ZenohArgs { mode: None, listen: vec![], connect: vec![], config: None, multicast_scouting: false, tls: None, insecure: false, max_sessions: DEFAULT_MAX_SESSIONS }
    }
}

/// Links in their (TLS) handshake at once, at most (zenoh's default: 100,
/// each held up to its 10 s accept timeout): a peer opening connections it
/// never finishes holds at most this many.
pub const MAX_PENDING_HANDSHAKES: usize = 16;

/// Whether a zenoh locator (`tcp/127.0.0.1:7447`, `tcp/[::1]:7447`,
/// `unixsock-stream/path`, ...) only accepts connections from this host.
pub fn is_local_endpoint(e: &str) -> bool {
    let e = e.split(['#', '?']).next().unwrap_or(e);
    let Some((proto, addr)) = e.split_once('/') else { return false };
    if proto.starts_with("unixsock") || proto == "unixpipe" {
        return true;
    }
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h).trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost") || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// The safe default of a listening process without `--tls`: every listen
/// endpoint of `c` (the flags', a `--config` file's, or zenoh's default,
/// which listens on every interface) must be local, unless `--insecure`.
pub fn check_plain_listen(c: &zenoh::Config, a: &ZenohArgs) -> Result<(), ZenohConfigError> {
    if a.tls.is_some() || a.insecure {
        return Ok(());
    }
    let mode = c.get_json("mode").unwrap_or_default().trim_matches('"').to_string();
    let v: serde_json::Value = serde_json::from_str(&c.get_json("listen/endpoints").unwrap_or_default()).unwrap_or(serde_json::Value::Null);
    let list: Vec<String> = match &v {
        serde_json::Value::Array(a) => a.iter().filter_map(|x| x.as_str().map(str::to_string)).collect(),
        // zenoh's per-mode default: the list of this process's mode.
        serde_json::Value::Object(m) => m.get(&mode).and_then(|x| x.as_array()).into_iter().flatten().filter_map(|x| x.as_str().map(str::to_string)).collect(),
        _ => vec![],
    };
    match list.iter().find(|e| !is_local_endpoint(e)) {
        Some(e) => Err(ZenohConfigError(format!(
            "listening on {e:?} with plain zenoh: anyone who reaches it can join the run and steer its actors. Use --tls DIR (credentials from `learner certs`), listen on loopback (tcp/127.0.0.1:PORT), or pass --insecure on a network you trust"
        ))),
        None => Ok(()),
    }
}

/// zenoh's transmit queue of data messages, in batches.
const DATA_QUEUE: &str = "transport/link/tx/queue/size/data";
/// zenoh 1.10's default size of it (as `get_json` writes it).
const DEFAULT_DATA_QUEUE: &str = "2";
/// maxent's size of it: zenoh's largest.
pub const DATA_QUEUE_BATCHES: usize = 16;

/// An invalid zenoh option.
#[derive(Debug, thiserror::Error)]
#[error("zenoh configuration: {0}")]
pub struct ZenohConfigError(pub String);

impl TryFrom<&ZenohArgs> for zenoh::Config {
    type Error = ZenohConfigError;

    fn try_from(a: &ZenohArgs) -> Result<zenoh::Config, ZenohConfigError> {
        let err = |e: zenoh::Error| ZenohConfigError(e.to_string());
        let mut c = match &a.config {
            Some(p) => zenoh::Config::from_file(p).map_err(err)?,
            None => zenoh::Config::default(),
        };
        let mode = match a.mode {
            Some(Mode::Client) => "client",
            Some(Mode::Router) => "router",
            Some(Mode::Peer) | None => "peer",
        };
        c.insert_json5("mode", &format!("{mode:?}")).map_err(err)?;
        let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        if !a.listen.is_empty() {
            c.insert_json5("listen/endpoints", &list(&a.listen)).map_err(err)?;
        }
        if !a.connect.is_empty() {
            c.insert_json5("connect/endpoints", &list(&a.connect)).map_err(err)?;
        }
        c.insert_json5("scouting/multicast/enabled", if a.multicast_scouting { "true" } else { "false" }).map_err(err)?;
        // Keep retrying the connect endpoints: a peer that is not up yet, or
        // restarts, is reached when it comes (back).
        c.insert_json5("connect/exit_on_failure", "false").map_err(err)?;
        // A client waits for its endpoint too (zenoh's client default is to give up at once).
        c.insert_json5("connect/timeout_ms", "{ router: -1, peer: -1, client: -1 }").map_err(err)?;
        c.insert_json5("connect/retry", "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }").map_err(err)?;
        // No message larger than the codec accepts is reassembled (zenoh's default is 1 GiB).
        let max = maxent_proto::codec::MAX_MESSAGE_BYTES + 1024;
        c.insert_json5("transport/link/rx/max_message_size", &max.to_string()).map_err(err)?;
        // A policy broadcast (Hopper's: 275 KB, five 64 KB batches) fits each
        // transport's data queue whole, so the publisher fills all of them
        // at once instead of waiting, per actor in turn, for the transmit
        // thread to drain two batches (zenoh's default). Batches are
        // allocated lazily. A --config file's own size is kept.
        if c.get_json(DATA_QUEUE).ok().is_none_or(|v| v == DEFAULT_DATA_QUEUE) {
            c.insert_json5(DATA_QUEUE, &DATA_QUEUE_BATCHES.to_string()).map_err(err)?;
        }
        // Sessions and pending handshakes bounded by configuration, not by zenoh's defaults.
        if c.get_json("transport/unicast/max_sessions").ok().is_none_or(|v| v == "1000") {
            c.insert_json5("transport/unicast/max_sessions", &a.max_sessions.max(1).to_string()).map_err(err)?;
        }
        if c.get_json("transport/unicast/accept_pending").ok().is_none_or(|v| v == "100") {
            c.insert_json5("transport/unicast/accept_pending", &MAX_PENDING_HANDSHAKES.to_string()).map_err(err)?;
        }
        fd_budget(a.max_sessions)?;
        Ok(c)
    }
}

/// File descriptors a process needs beyond its sessions' links (listeners,
/// handshakes in progress, checkpoints, logs, the runtime's own).
pub const FD_OVERHEAD: u64 = MAX_PENDING_HANDSHAKES as u64 + 128;

/// Makes sure `max_sessions` sessions fit the file-descriptor limit: raises
/// the soft limit (up to the hard one) where it is lower than the sessions
/// need, or says which flag or limit to change. A session that cannot get a
/// descriptor would otherwise fail inside zenoh, later, with EMFILE.
pub fn fd_budget(max_sessions: usize) -> Result<u64, ZenohConfigError> {
    let need = max_sessions as u64 + FD_OVERHEAD;
    #[cfg(unix)]
    {
        let mut l = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        // SAFETY: getrlimit/setrlimit read and write only the struct passed.
        if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) } != 0 {
            return Ok(need);
        }
        if (l.rlim_cur as u64) < need {
            if (l.rlim_max as u64) < need {
                return Err(ZenohConfigError(format!(
                    "--max-sessions {max_sessions} needs about {need} file descriptors, and this process may open at most {} (ulimit -Hn): lower --max-sessions or raise the limit",
                    l.rlim_max
                )));
            }
            let raised = libc::rlimit { rlim_cur: need as libc::rlim_t, rlim_max: l.rlim_max };
            if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } != 0 {
                return Err(ZenohConfigError(format!("--max-sessions {max_sessions}: could not raise the file-descriptor limit from {} to {need}: {}", l.rlim_cur, std::io::Error::last_os_error())));
            }
        }
    }
    Ok(need)
}

/// The certificate common names of the two roles.
pub const LEARNER_CN: &str = "learner";
pub const ACTOR_CN: &str = "actor";
/// The common name of a site router's certificate (`learner router --tls DIR`).
pub const ROUTER_CN: &str = "router";

/// The common name of the certificate made for actor `id` (`learner certs --actor-id ID`).
pub fn actor_cn(id: &str) -> String {
    format!("actor-{id}")
}

/// The list of per-actor certificates a credentials directory holds (one id per line).
pub const ACTOR_IDS_FILE: &str = "actor-ids.txt";

/// The common name of the certificate made for evaluator `id` (`learner certs --evaluator-id ID`).
pub fn evaluator_cn(id: &str) -> String {
    format!("evaluator-{id}")
}

/// The list of evaluator certificates a credentials directory holds (one id per line).
pub const EVALUATOR_IDS_FILE: &str = "evaluator-ids.txt";

/// The ids listed in `file` of `dir` (none if the file is absent), each checked.
fn read_ids(dir: &std::path::Path, file: &str) -> Result<Vec<String>, ZenohConfigError> {
    let text = std::fs::read_to_string(dir.join(file)).unwrap_or_default();
    let ids: Vec<String> = text.lines().map(str::trim).filter(|l| !l.is_empty()).map(str::to_string).collect();
    for id in &ids {
        maxent_proto::keys::check_actor_id(id).map_err(|e| ZenohConfigError(format!("{file}: {e}")))?;
    }
    Ok(ids)
}

fn need(dir: &std::path::Path, name: &str) -> Result<String, ZenohConfigError> {
    let p = dir.join(name);
    if !p.is_file() {
        return Err(ZenohConfigError(format!("--tls {}: {name} is missing (make credentials with `learner certs --out {}`)", dir.display(), dir.display())));
    }
    // zenoh reads the files itself; paths go into the config as JSON strings.
    let abs = std::fs::canonicalize(&p).map_err(|e| ZenohConfigError(format!("{}: {e}", p.display())))?;
    serde_json::to_string(&abs.display().to_string()).map_err(|e| ZenohConfigError(e.to_string()))
}

fn only_tls_endpoints(c: &zenoh::Config, which: &str) -> Result<(), ZenohConfigError> {
    let v = c.get_json(&format!("{which}/endpoints")).unwrap_or_default();
    let eps: serde_json::Value = serde_json::from_str(&v).unwrap_or(serde_json::Value::Null);
    let list: Vec<String> = match &eps {
        serde_json::Value::Array(a) => a.iter().filter_map(|x| x.as_str().map(str::to_string)).collect(),
        // Router/peer/client-specific maps: check every string inside.
        serde_json::Value::Object(m) => m.values().filter_map(|x| x.as_array()).flatten().filter_map(|x| x.as_str().map(str::to_string)).collect(),
        _ => vec![],
    };
    if let Some(bad) = list.iter().find(|e| !e.starts_with("tls/")) {
        return Err(ZenohConfigError(format!("--tls: {which} endpoint {bad:?} is not tls/...; with --tls every endpoint must be TLS")));
    }
    Ok(())
}

/// The learner's side of `--tls DIR`: listen with `learner.pem`/`learner.key`,
/// require client certificates signed by `ca.pem`, TLS only, and
/// [`learner_acl`] for run `run`.
pub fn secure_learner(c: &mut zenoh::Config, dir: &std::path::Path, run: &str) -> Result<(), ZenohConfigError> {
    let tls = format!(
        "{{ root_ca_certificate: {}, listen_certificate: {}, listen_private_key: {}, enable_mtls: true, verify_name_on_connect: true, close_link_on_expiration: true }}",
        need(dir, "ca.pem")?,
        need(dir, "learner.pem")?,
        need(dir, "learner.key")?
    );
    secure_node(c, dir, run, &tls, "learner.pem")
}

/// A site router's side of `--tls DIR` (`learner router`): listen for the
/// site's actors and connect to the learner with `router.pem`/`router.key`
/// (CN `router`), trusting only `ca.pem`, TLS only, and the same
/// [`learner_acl`] as the learner for the actors behind it, so a per-actor
/// certificate is held to its own keys at the router; the learner, in turn,
/// gives the router what the shared actor certificate may do.
pub fn secure_router(c: &mut zenoh::Config, dir: &std::path::Path, run: &str) -> Result<(), ZenohConfigError> {
    let (ca, cert, key) = (need(dir, "ca.pem")?, need(dir, "router.pem")?, need(dir, "router.key")?);
    let tls = format!(
        "{{ root_ca_certificate: {ca}, listen_certificate: {cert}, listen_private_key: {key}, connect_certificate: {cert}, connect_private_key: {key}, enable_mtls: true, verify_name_on_connect: true, close_link_on_expiration: true }}"
    );
    c.insert_json5("mode", "\"router\"").map_err(|e| ZenohConfigError(e.to_string()))?;
    secure_node(c, dir, run, &tls, "router.pem")
}

/// TLS settings `tls`, TLS endpoints only, `ca.pem` and the node's own
/// certificate `own` within their validity ([`expiry::check`]), and
/// [`learner_acl`] for run `run` with the ids in `actor-ids.txt` and `evaluator-ids.txt`.
fn secure_node(c: &mut zenoh::Config, dir: &std::path::Path, run: &str, tls: &str, own: &str) -> Result<(), ZenohConfigError> {
    let err = |e: zenoh::Error| ZenohConfigError(e.to_string());
    c.insert_json5("transport/link/tls", tls).map_err(err)?;
    c.insert_json5("transport/link/protocols", "[\"tls\"]").map_err(err)?;
    only_tls_endpoints(c, "listen")?;
    only_tls_endpoints(c, "connect")?;
    expiry::check(dir, &["ca.pem", own], expiry::now())?;
    expiry::watch(dir, &["ca.pem", own]);
    let (actors, evaluators) = (read_ids(dir, ACTOR_IDS_FILE)?, read_ids(dir, EVALUATOR_IDS_FILE)?);
    let (actors, evaluators): (Vec<&str>, Vec<&str>) = (actors.iter().map(String::as_str).collect(), evaluators.iter().map(String::as_str).collect());
    let keys = Keys::new(run).map_err(|e| ZenohConfigError(format!("--run: {e}")))?;
    c.insert_json5("access_control", &learner_acl(&keys, &actors, &evaluators)).map_err(err)?;
    Ok(())
}

/// The actor's side of `--tls DIR`: a zenoh client presenting its own
/// certificate ([`actor_certificate`]), trusting only the learner
/// certificates `ca.pem` signed.
pub fn secure_actor(c: &mut zenoh::Config, dir: &std::path::Path, id: Option<&str>, eval: bool) -> Result<(), ZenohConfigError> {
    let err = |e: zenoh::Error| ZenohConfigError(e.to_string());
    let own = actor_certificate(dir, id, eval)?;
    let tls = format!(
        "{{ root_ca_certificate: {}, connect_certificate: {}, connect_private_key: {}, enable_mtls: true, verify_name_on_connect: true, close_link_on_expiration: true }}",
        need(dir, "ca.pem")?,
        need(dir, &format!("{own}.pem"))?,
        need(dir, &format!("{own}.key"))?
    );
    c.insert_json5("transport/link/tls", &tls).map_err(err)?;
    c.insert_json5("transport/link/protocols", "[\"tls\"]").map_err(err)?;
    // Actors are clients of the learner: every message passes its access control.
    c.insert_json5("mode", "\"client\"").map_err(err)?;
    only_tls_endpoints(c, "connect")?;
    expiry::check(dir, &["ca.pem", &format!("{own}.pem")], expiry::now())?;
    expiry::watch(dir, &["ca.pem", &format!("{own}.pem")]);
    Ok(())
}

/// Which certificate of `dir` an actor (`eval`: an evaluator) with `id`
/// presents: its own (`actor-<id>` / `evaluator-<id>`), else the shared
/// `actor` certificate if the directory has one (never for an evaluator:
/// the shared certificate may not report evaluations); a clear error otherwise.
pub fn actor_certificate(dir: &std::path::Path, id: Option<&str>, eval: bool) -> Result<String, ZenohConfigError> {
    let has = |cn: &str| dir.join(format!("{cn}.pem")).is_file();
    let (role, own) = if eval { ("--evaluator-id", id.map(evaluator_cn)) } else { ("--actor-id", id.map(actor_cn)) };
    if let Some(cn) = own.filter(|cn| has(cn)) {
        return Ok(cn);
    }
    if !eval && has(ACTOR_CN) {
        return Ok(ACTOR_CN.to_string());
    }
    let who = id.map(|i| format!("id {i:?}")).unwrap_or_else(|| "this process (no --id)".into());
    Err(ZenohConfigError(format!(
        "--tls {}: no certificate for {} {who}: make one with `learner certs --out {} --reuse-ca {role} ID` and start with --id ID{}",
        dir.display(),
        if eval { "evaluator" } else { "actor" },
        dir.display(),
        if eval { "" } else { " (or opt in to one shared actor certificate with --shared-actor-cert: see docs/security.md)" }
    )))
}

/// The learner's zenoh access control for the run of `keys`, by certificate
/// common name; everything not listed is denied. Every key expression comes
/// from [`Keys`], the one place the run's keys are spelled.
///
/// - `learner` (another learner process of the run, e.g. a standby): everything under `maxent/<run>/**`.
/// - `actor-<id>` (one per id in `actor-ids.txt`): put on `transitions/<id>`
///   and `episodes/<id>`, a liveliness token on `alive/<id>`; subscribe to
///   `policy` and `control`, query `info/<id>` and `policy/latest/<id>`,
///   watch `alive/learner`. Its own keys only: it cannot speak, or ask, for
///   another id (zenoh's access control admits a query whose key a rule
///   includes, so `info/*` is not `info/<id>`).
/// - `evaluator-<id>` (one per id in `evaluator-ids.txt`): put on
///   `evaluations/<id>` (the only way an evaluation return reaches the
///   learner), a token on `alive/<id>`, queries on its own id, and the same subscriptions.
/// - `actor` (the shared actor certificate, only made on an explicit
///   `learner certs --shared-actor-cert`): put on `transitions/*` and
///   `episodes/*`, a token on `alive/*` and queries for any id, but never on
///   `evaluations/*`. Its holders can speak for each other (the ids are
///   checked against the key, not against a certificate).
/// - `router` (a site router, `learner router`): what the actors and
///   evaluators behind it may do, for any id (the router holds each of them
///   to its own certificate's rules with this same access control: the
///   learner trusts the router to).
///
/// No actor or evaluator gets `put` on `policy`/`control`, `declare_queryable`
/// or `reply`: their weights, control and query answers never reach anyone.
/// The egress rules let the learner's own messages and declarations reach
/// the actors (zenoh clients only send to declared subscribers and queryables).
pub fn learner_acl(keys: &Keys, actor_ids: &[&str], evaluator_ids: &[&str]) -> String {
    let k = |key: String| format!("\"{key}\"");
    let rule = |id: &str, msgs: &[&str], flow: &str, keys: &[String]| {
        let msgs: Vec<String> = msgs.iter().map(|m| format!("\"{m}\"")).collect();
        format!(
            "{{ id: \"{id}\", messages: [{}], flows: [\"{flow}\"], permission: \"allow\", key_exprs: [{}] }}",
            msgs.join(", "),
            keys.join(", ")
        )
    };
    let all = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"];
    let mut rules = vec![
        rule("learner_in", &all, "ingress", &[k(keys.everything())]),
        rule("learner_out", &all, "egress", &[k(keys.everything())]),
        // What every actor and evaluator may ask for.
        rule("actor_subscribe", &["declare_subscriber"], "ingress", &[k(keys.policy()), k(keys.control())]),
        // Queries name the asker's id (the learner limits each id's rate).
        rule("any_actor_query", &["query"], "ingress", &[k(keys.info_all()), k(keys.policy_latest_all())]),
        rule("actor_watch_learner", &["declare_liveliness_subscriber", "liveliness_query"], "ingress", &[k(keys.alive_learner())]),
        // What the learner sends every actor.
        rule("to_actor_put", &["put"], "egress", &[k(keys.policy()), k(keys.control())]),
        rule("to_actor_reply", &["reply"], "egress", &[k(keys.info_all()), k(keys.policy_latest_all()), k(keys.alive_learner())]),
        rule("to_actor_token", &["liveliness_token"], "egress", &[k(keys.alive_learner())]),
        rule("to_actor_decl_sub", &["declare_subscriber"], "egress", &[k(keys.transitions_all()), k(keys.episodes_all()), k(keys.evaluations_all())]),
        rule("to_actor_decl_qabl", &["declare_queryable"], "egress", &[k(keys.info_all()), k(keys.policy_latest_all())]),
        rule("to_actor_decl_live", &["declare_liveliness_subscriber"], "egress", &[k(keys.alive_all())]),
        // Any id: the shared actor certificate and routers (the learner checks that key and payload agree).
        rule("any_actor_put", &["put"], "ingress", &[k(keys.transitions_all()), k(keys.episodes_all())]),
        rule("any_actor_token", &["liveliness_token"], "ingress", &[k(keys.alive_all())]),
        // Routers only: the evaluators behind them.
        rule("any_evaluation_put", &["put"], "ingress", &[k(keys.evaluations_all())]),
    ];
    let common = ["actor_subscribe", "actor_watch_learner", "to_actor_put", "to_actor_reply", "to_actor_token", "to_actor_decl_sub", "to_actor_decl_qabl", "to_actor_decl_live"];
    let quote = |v: &[String]| v.iter().map(|r| format!("\"{r}\"")).collect::<Vec<_>>().join(", ");
    let with = |extra: &[String]| -> String {
        let mut v: Vec<String> = common.iter().map(|s| s.to_string()).collect();
        v.extend(extra.iter().cloned());
        quote(&v)
    };
    let mut subjects = vec![
        format!("{{ id: \"learner\", cert_common_names: [\"{LEARNER_CN}\"] }}"),
        format!("{{ id: \"actor\", cert_common_names: [\"{ACTOR_CN}\"] }}"),
        format!("{{ id: \"router\", cert_common_names: [\"{ROUTER_CN}\"] }}"),
    ];
    let any = ["any_actor_put".to_string(), "any_actor_token".to_string(), "any_actor_query".to_string()];
    let mut policies = vec![
        format!("{{ id: \"p_learner\", rules: [\"learner_in\", \"learner_out\"], subjects: [\"learner\"] }}"),
        format!("{{ id: \"p_actor\", rules: [{}], subjects: [\"actor\"] }}", with(&any)),
        format!("{{ id: \"p_router\", rules: [{}], subjects: [\"router\"] }}", with(&[any[0].clone(), any[1].clone(), any[2].clone(), "any_evaluation_put".into()])),
    ];
    for (i, id) in actor_ids.iter().enumerate() {
        rules.push(rule(&format!("own_put_{i}"), &["put"], "ingress", &[k(keys.transitions(id)), k(keys.episodes(id))]));
        rules.push(rule(&format!("own_token_{i}"), &["liveliness_token"], "ingress", &[k(keys.alive(id))]));
        rules.push(rule(&format!("own_query_{i}"), &["query"], "ingress", &[k(keys.info(id)), k(keys.policy_latest(id))]));
        subjects.push(format!("{{ id: \"actor_{i}\", cert_common_names: [\"{}\"] }}", actor_cn(id)));
        policies.push(format!("{{ id: \"p_actor_{i}\", rules: [{}], subjects: [\"actor_{i}\"] }}", with(&[format!("own_put_{i}"), format!("own_token_{i}"), format!("own_query_{i}")])));
    }
    for (i, id) in evaluator_ids.iter().enumerate() {
        rules.push(rule(&format!("eval_put_{i}"), &["put"], "ingress", &[k(keys.evaluations(id))]));
        rules.push(rule(&format!("eval_token_{i}"), &["liveliness_token"], "ingress", &[k(keys.alive(id))]));
        rules.push(rule(&format!("eval_query_{i}"), &["query"], "ingress", &[k(keys.info(id)), k(keys.policy_latest(id))]));
        subjects.push(format!("{{ id: \"evaluator_{i}\", cert_common_names: [\"{}\"] }}", evaluator_cn(id)));
        policies.push(format!("{{ id: \"p_evaluator_{i}\", rules: [{}], subjects: [\"evaluator_{i}\"] }}", with(&[format!("eval_put_{i}"), format!("eval_token_{i}"), format!("eval_query_{i}")])));
    }
    format!(
        "{{ enabled: true, default_permission: \"deny\", rules: [{}], subjects: [{}], policies: [{}] }}",
        rules.join(", "),
        subjects.join(", "),
        policies.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_zenoh_listens_beyond_loopback_only_when_asked() {
        for local in ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447", "unixsock-stream//tmp/z.sock", "tcp/127.0.0.1:7447#iface=lo"] {
            assert!(is_local_endpoint(local), "{local}");
        }
        for remote in ["tcp/0.0.0.0:7447", "tcp/[::]:0", "tcp/10.0.0.1:7447", "udp/192.168.1.2:7447", "tls/example.org:7447"] {
            assert!(!is_local_endpoint(remote), "{remote}");
        }
        let cfg = |a: &ZenohArgs| zenoh::Config::try_from(a).unwrap();
        let lo = ZenohArgs { listen: vec!["tcp/127.0.0.1:7447".into()], ..ZenohArgs::default() };
        assert!(check_plain_listen(&cfg(&lo), &lo).is_ok());
        let all = ZenohArgs { listen: vec!["tcp/0.0.0.0:7447".into()], ..ZenohArgs::default() };
        let e = check_plain_listen(&cfg(&all), &all).unwrap_err().to_string();
        assert!(e.contains("--tls") && e.contains("--insecure"), "{e}");
        let asked = ZenohArgs { insecure: true, ..all.clone() };
        assert!(check_plain_listen(&cfg(&asked), &asked).is_ok());
        assert_eq!(cfg(&lo).get_json("transport/unicast/max_sessions").unwrap(), DEFAULT_MAX_SESSIONS.to_string());
        assert_eq!(cfg(&lo).get_json("transport/unicast/accept_pending").unwrap(), MAX_PENDING_HANDSHAKES.to_string());
        // No --listen: zenoh's default listens on every interface.
        let none = ZenohArgs::default();
        assert!(check_plain_listen(&cfg(&none), &none).is_err(), "{:?}", cfg(&none).get_json("listen/endpoints"));
    }

    #[test]
    fn the_acl_parses_as_zenoh_config() {
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &learner_acl(&Keys::new("run-1").unwrap(), &["a1", "b.2"], &["e1"])).unwrap();
        let acl = c.get_json("access_control").unwrap();
        assert!(acl.contains("actor-a1") && acl.contains("maxent/run-1/transitions/b.2"), "{acl}");
        assert!(!acl.contains("\"maxent/run-1/policy\"],\"messages\":[\"put\"],\"flows\":[\"ingress\"]"));
    }

    #[test]
    fn a_policy_fits_the_data_queue_unless_a_config_file_says_otherwise() {
        // The default this build replaces is zenoh's (else the check above never fires).
        assert_eq!(zenoh::Config::default().get_json(DATA_QUEUE).unwrap(), DEFAULT_DATA_QUEUE);
        let c = zenoh::Config::try_from(&ZenohArgs::default()).unwrap();
        assert_eq!(c.get_json(DATA_QUEUE).unwrap(), DATA_QUEUE_BATCHES.to_string());
        let f = std::env::temp_dir().join(format!("maxent-queue-{}.json5", std::process::id()));
        std::fs::write(&f, "{ transport: { link: { tx: { queue: { size: { data: 4 } } } } } }").unwrap();
        let c = zenoh::Config::try_from(&ZenohArgs { config: Some(f.clone()), ..ZenohArgs::default() }).unwrap();
        std::fs::remove_file(&f).unwrap();
        assert_eq!(c.get_json(DATA_QUEUE).unwrap(), "4", "the user's own size stays");
    }

    #[test]
    fn sessions_are_bounded_by_the_file_descriptors_there_are() {
        let mut l = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) }, 0);
        assert_eq!(fd_budget(DEFAULT_MAX_SESSIONS).unwrap(), DEFAULT_MAX_SESSIONS as u64 + FD_OVERHEAD);
        if (l.rlim_max as u64) < u64::MAX / 2 {
            let e = fd_budget(l.rlim_max as usize + 1).unwrap_err();
            assert!(e.0.contains("--max-sessions") && e.0.contains("ulimit"), "{}", e.0);
        }
        let mut now = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut now) };
        assert!(now.rlim_cur as u64 >= DEFAULT_MAX_SESSIONS as u64 + FD_OVERHEAD, "the soft limit fits the default sessions");
    }

    #[test]
    fn plain_endpoints_are_refused_with_tls() {
        let d = std::env::temp_dir().join(format!("maxent-net-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        for f in ["ca.pem", "learner.pem", "learner.key"] {
            std::fs::write(d.join(f), "x").unwrap();
        }
        let a = ZenohArgs { listen: vec!["tcp/127.0.0.1:7447".into()], ..ZenohArgs::default() };
        let mut c = zenoh::Config::try_from(&a).unwrap();
        let e = secure_learner(&mut c, &d, "r").unwrap_err();
        assert!(e.0.contains("not tls/"), "{}", e.0);
        let a = ZenohArgs { listen: vec!["tls/127.0.0.1:7447".into()], ..ZenohArgs::default() };
        let mut c = zenoh::Config::try_from(&a).unwrap();
        let e = secure_learner(&mut c, &d, "r").unwrap_err();
        assert!(e.0.contains("not a PEM certificate"), "a file that is no certificate is refused, with its name: {}", e.0);
        std::fs::remove_file(d.join("learner.key")).unwrap();
        let e = secure_learner(&mut c, &d, "r").unwrap_err();
        assert!(e.0.contains("learner.key is missing"), "{}", e.0);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
