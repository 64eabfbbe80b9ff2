//! `learner router`: a site's zenoh router between its actors and a learner
//! elsewhere.
//!
//! ```text
//!   site (host C, ...)            site router (host B)               learner (host A)
//!   actor --connect tls/B:7447 ─┐
//!   actor --connect tls/B:7447 ─┼─▶ learner router --listen tls/B:7447 ──WAN──▶ learner --listen tls/A:7447
//!   actor --connect tls/B:7447 ─┘           --connect tls/A:7447
//! ```
//!
//! The actors are zenoh clients of the router; the router is one zenoh
//! session (mode `router`) that forwards their transitions, episodes,
//! liveliness and queries to the learner, and the learner's policy,
//! control and replies back, over one link across the WAN, however many
//! actors the site has. It holds no state of the run: restarting it is a
//! reconnect for everyone behind it.
//!
//! With `--tls DIR` it presents `router.pem` (CN `router`) to both sides,
//! and applies the learner's access control ([`maxent_net::learner_acl`])
//! to the actors behind it, so a per-actor certificate is held to its own
//! keys at the router; the learner gives the router what the shared actor
//! certificate may do (`maxent_net::secure_router`).
//!
//! It logs who is connected (clients, peers, routers, from zenoh's admin
//! space) when that changes, and writes it to `--status FILE` if asked.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// What `learner router` runs with.
#[derive(Debug, Clone)]
pub struct RouterConfig {
    /// The zenoh session's configuration (mode router; TLS and access control with `--tls`).
    pub zenoh: zenoh::Config,
    /// How often the router looks at its sessions, and logs them if they changed.
    pub log_every: Duration,
    /// Where to write [`RouterStatus`] as JSON each `log_every` (none: not written).
    pub status: Option<PathBuf>,
}

/// The router's sessions, as `--status FILE` holds them.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RouterStatus {
    /// The router's zenoh id.
    pub zid: String,
    /// Open sessions by the other side's kind (`client`, `peer`, `router`).
    pub sessions: BTreeMap<String, usize>,
}

/// The router's own sessions from its admin space (`@/<zid>/router`).
async fn sessions(session: &zenoh::Session) -> anyhow::Result<BTreeMap<String, usize>> {
    let zid = session.zid();
    let replies = session
        .get(format!("@/{zid}/router"))
        .timeout(Duration::from_secs(2))
        .await
        .map_err(|e| anyhow::anyhow!("admin space query: {e}"))?;
    let mut by_kind = BTreeMap::new();
    while let Ok(r) = replies.recv_async().await {
        let Ok(sample) = r.result() else { continue };
        let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes())?;
        for s in v.get("sessions").and_then(|s| s.as_array()).into_iter().flatten() {
            let kind = s.get("whatami").and_then(|w| w.as_str()).unwrap_or("unknown").to_string();
            *by_kind.entry(kind).or_insert(0) += 1;
        }
    }
    Ok(by_kind)
}

/// Runs the router until `shutdown` resolves.
pub async fn run(cfg: RouterConfig, shutdown: impl std::future::Future<Output = ()> + Send) -> anyhow::Result<()> {
    let session = zenoh::open(cfg.zenoh.clone()).await.map_err(|e| anyhow::anyhow!("zenoh open: {e}"))?;
    let listen = cfg.zenoh.get_json("listen/endpoints").unwrap_or_default();
    let connect = cfg.zenoh.get_json("connect/endpoints").unwrap_or_default();
    tracing::info!(zid = %session.zid(), listen = %listen, connect = %connect, "router up");
    tokio::pin!(shutdown);
    let mut tick = tokio::time::interval(cfg.log_every);
    let mut last = RouterStatus { zid: session.zid().to_string(), sessions: BTreeMap::new() };
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = tick.tick() => {
                match sessions(&session).await {
                    Ok(now) => {
                        if now != last.sessions {
                            tracing::info!(sessions = ?now, "router sessions");
                            last.sessions = now;
                        }
                        if let Some(p) = &cfg.status {
                            let text = serde_json::to_vec_pretty(&last)?;
                            if let Err(e) = maxent_proto::write_atomic(p, &text) {
                                tracing::warn!("router status {}: {e}", p.display());
                            }
                        }
                    }
                    Err(e) => tracing::warn!("router sessions: {e:#}"),
                }
            }
        }
    }
    session.close().await.map_err(|e| anyhow::anyhow!("zenoh close: {e}"))?;
    tracing::info!("router stopped");
    Ok(())
}
