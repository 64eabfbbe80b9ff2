//! Multi-host: the README's TLS commands on separate network stacks (Linux
//! network namespaces made and removed by the test, `maxent_tests::netns`),
//! with a WAN between the hosts: 50 ms ± 10 ms one way and 1% loss in each
//! direction (the `wan` emulator; these kernels have no `sch_netem`).
//!
//! - `direct`: the learner (and the evaluator) on host A; actors on hosts B
//!   and C connect to A across the WAN; C's link goes down for 30 s and
//!   comes back. The run learns InvertedPendulum-v5 to >= 950, no process
//!   dies, C's actor reconnects by itself and its outbox stays bounded.
//! - `router`: the actors on host C reach the learner only through a site
//!   router (`learner router`) on host B, which crosses the WAN to A; C has
//!   no route to A. The learner lists the actors behind the router, and the
//!   run learns.
//!
//! - `lockstep`: a lockstep run (`learner --lockstep`) of actors on hosts
//!   B and C across the WAN ends with the state of `learner train --envs
//!   4`, bit for bit: delay, jitter and loss change when ticks go in, not
//!   what goes in.
//!
//! Needs root (to make namespaces) and /dev/net/tun; fails, never skips,
//! without them. Run one at a time (they share 2 cores).
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use maxent_learner::router::RouterStatus;
use maxent_tests::cluster::{actor_args, actor_status, bin_dir, learner_args, learner_state, learner_status, wait_for, Proc};
use maxent_tests::netns::Lab;
use maxent_tests::temp_dir;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

const LEARNER_ADDR: &str = "10.213.1.1";
const ROUTER_SITE_ADDR: &str = "10.213.9.1";
/// The WAN: 50 ms ± 10 ms each way, 1% loss each way.
const WAN: &str = "50:10:0.01";

fn certs(pki: &Path, extra: &[&str]) {
    let st = Command::new(bin_dir().join("learner"))
        .args(["certs", "--out"])
        .arg(pki)
        .args(["--san", LEARNER_ADDR, "--router-san", ROUTER_SITE_ADDR])
        .args(extra)
        .status()
        .expect("learner certs");
    assert!(st.success(), "learner certs failed");
}

fn learner_flags(tls: &str) -> Vec<&str> {
    vec!["--tls", tls, "--env", "InvertedPendulum-v5", "--seed", "3", "--start-steps", "5000", "--weight-sync-period", "50", "--checkpoint-every", "0"]
}

/// The `wan` emulator in router namespace `w`, impairing `subnets`.
fn start_wan(lab: &Lab, w: &str, subnets: &[&str], dir: &Path) -> Proc {
    start_wan_with(lab, w, subnets, dir, &[])
}

/// [`start_wan`] with more of the emulator's flags (e.g. `--reorder P`).
fn start_wan_with(lab: &Lab, w: &str, subnets: &[&str], dir: &Path, extra: &[&str]) -> Proc {
    let mut args = vec!["--dev".to_string(), "tun0".into(), "--seed".into(), "1".into()];
    args.extend(extra.iter().map(|a| a.to_string()));
    for s in subnets {
        args.extend(["--impair".to_string(), format!("{s}:{WAN}")]);
    }
    lab.spawn(w, Path::new(env!("CARGO_BIN_EXE_wan")), &args, &dir.join("wan.log"), "wan")
}

/// The wan emulator's last counters: (read, lost).
fn wan_counters(dir: &Path) -> (u64, u64) {
    let c = wan_counter(dir);
    (c("read"), c("lost"))
}

/// The wan emulator's last value of each counter (`read`, `lost`, `reordered`, ...).
fn wan_counter(dir: &Path) -> impl Fn(&str) -> u64 {
    let log = std::fs::read_to_string(dir.join("wan.log")).unwrap_or_default();
    let line = log.lines().rev().find(|l| l.starts_with("wan: read")).unwrap_or("").to_string();
    move |k: &str| {
        let w: Vec<&str> = line.split_whitespace().collect();
        w.iter().position(|x| *x == k).and_then(|i| w.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(0)
    }
}

/// Seconds for a TCP handshake from namespace `ns` to `addr:port` (one round trip).
fn tcp_rtt(ns: &str, addr: &str, port: u16) -> f64 {
    let code = format!(
        "import socket,time\nbest=9.0\nfor _ in range(5):\n  t=time.time(); s=socket.create_connection(('{addr}',{port}),5); best=min(best,time.time()-t); s.close()\nprint(best)"
    );
    let out = Command::new("ip").args(["netns", "exec", ns, "python3", "-c", &code]).output().expect("python3 in the namespace");
    assert!(out.status.success(), "TCP connect from {ns} to {addr}:{port}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().parse().expect("seconds")
}

fn start_learner(lab: &Lab, ns: &str, run: &str, dir: &Path, tls: &str) -> Proc {
    let ep = format!("tls/{LEARNER_ADDR}:7447");
    lab.spawn(ns, &bin_dir().join("learner"), &learner_args(&ep, run, dir, &learner_flags(tls)), &dir.join("learner.log"), "learner")
}

fn start_actor(lab: &Lab, ns: &str, endpoint: &str, run: &str, id: &str, dir: &Path, extra: &[&str]) -> Proc {
    lab.spawn(ns, &bin_dir().join("actor"), &actor_args(endpoint, run, id, dir, extra), &dir.join(format!("{id}.log")), id)
}

fn all_alive(procs: &mut [&mut Proc]) {
    for p in procs.iter_mut() {
        assert!(p.alive(), "{} died", p.name);
    }
}

/// Hosts A (learner), B, C (actors) behind router namespace W, each on its own /24.
fn wan_lab(lab: &mut Lab) -> (String, String, String, String) {
    let (a, b, c, w) = (lab.host("a"), lab.host("b"), lab.host("c"), lab.host("w"));
    lab.link(&a, "eth0", &format!("{LEARNER_ADDR}/24"), &w, "wa", "10.213.1.254/24");
    lab.link(&b, "eth0", "10.213.2.1/24", &w, "wb", "10.213.2.254/24");
    lab.link(&c, "eth0", "10.213.3.1/24", &w, "wc", "10.213.3.254/24");
    lab.default_route(&a, "10.213.1.254");
    lab.default_route(&b, "10.213.2.254");
    lab.default_route(&c, "10.213.3.254");
    lab.wan(&w, &["wa", "wb", "wc"]);
    (a, b, c, w)
}

#[test]
fn direct_actors_across_a_lossy_wan_survive_a_30s_link_cut_and_the_run_learns() {
    let _g = serial();
    let dir = temp_dir("multihost-direct");
    let pki: PathBuf = dir.join("pki");
    certs(&pki, &["--actor-id", "b1", "--actor-id", "c1", "--evaluator-id", "eval"]);
    let tls = pki.display().to_string();
    let mut lab = Lab::new();
    let (a, b, c, w) = wan_lab(&mut lab);
    let mut wan = start_wan(&lab, &w, &["10.213.2.0/24", "10.213.3.0/24"], &dir);
    let run = "mh-direct";
    let ep = format!("tls/{LEARNER_ADDR}:7447");
    let mut l = start_learner(&lab, &a, run, &dir, &tls);
    let mut ev = start_actor(&lab, &a, &ep, run, "eval", &dir, &["--tls", &tls, "--eval"]);
    let mut a1 = start_actor(&lab, &b, &ep, run, "b1", &dir, &["--tls", &tls, "--envs", "1"]);
    // C's actor keeps at most 64 batches while it cannot reach the learner.
    let mut a2 = start_actor(&lab, &c, &ep, run, "c1", &dir, &["--tls", &tls, "--envs", "1", "--outbox", "64"]);
    let st = wait_for("the learner lists b1, c1 and eval, training under way", Duration::from_secs(180), &dir, || {
        learner_status(&dir).filter(|s| s.actors_alive.len() == 3 && s.updates > 1500)
    });
    let rtt = tcp_rtt(&b, LEARNER_ADDR, 7447);
    eprintln!("TCP handshake B -> A: {:.0} ms (the WAN's round trip)", rtt * 1e3);
    assert!((0.07..2.0).contains(&rtt), "the WAN is not in the path: round trip {rtt} s");

    // Pull C's cable for 30 s.
    let c_before = actor_status(&dir, "c1").expect("c1 status");
    lab.set_link(&w, "wc", false);
    let cut = Instant::now();
    let c_away = wait_for("c1 knows its learner is away (zenoh lease)", Duration::from_secs(25), &dir, || actor_status(&dir, "c1").filter(|x| !x.learner_alive));
    let t_away = cut.elapsed();
    let s_cut = learner_status(&dir).expect("learner status");
    let (mut max_outbox, mut t_gone) = (0, None);
    while cut.elapsed() < Duration::from_secs(30) {
        if let Some(x) = actor_status(&dir, "c1") {
            max_outbox = max_outbox.max(x.outbox);
            assert!(x.outbox <= 64, "the outbox exceeded --outbox 64: {}", x.outbox);
        }
        if t_gone.is_none() && learner_status(&dir).is_some_and(|s| !s.actors_alive.iter().any(|x| x == "c1")) {
            t_gone = Some(cut.elapsed());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let during = actor_status(&dir, "c1").expect("c1 status");
    let s_during = learner_status(&dir).expect("learner status");
    assert!(s_during.updates > s_cut.updates, "training stopped while C was away: {} -> {}", s_cut.updates, s_during.updates);
    lab.set_link(&w, "wc", true);
    let up = Instant::now();
    let _back = wait_for("c1 is back: the learner lists it and it hears the learner", Duration::from_secs(60), &dir, || {
        let s = learner_status(&dir)?;
        let x = actor_status(&dir, "c1")?;
        (s.actors_alive.iter().any(|i| i == "c1") && x.learner_alive).then_some(x)
    });
    let t_back = up.elapsed();
    let resumed = wait_for("c1 sends again and its outbox drains", Duration::from_secs(120), &dir, || {
        actor_status(&dir, "c1").filter(|x| x.batches_sent > during.batches_sent && x.outbox == 0)
    });
    let t_sent = up.elapsed();

    let s = wait_for("deterministic evaluation return >= 950 across the WAN", Duration::from_secs(900), &dir, || {
        learner_status(&dir).filter(|s| s.best_eval_return.is_some_and(|r| r >= 950.0))
    });
    all_alive(&mut [&mut l, &mut ev, &mut a1, &mut a2, &mut wan]);
    let b1 = actor_status(&dir, "b1").expect("b1 status");
    let c1 = actor_status(&dir, "c1").expect("c1 status");
    let (read, lost) = wan_counters(&dir);
    eprintln!(
        "WAN: {read} packets, {lost} lost by the emulator; cut at updates {}: the learner dropped c1 after {:?} (None: still listed at 30 s), c1 saw the learner away after {:.1} s; \
         during the cut c1 stepped {} env steps, outbox peak {max_outbox} batches, dropped {} batches; after the link came back: listed again in {:.1} s \
         (c1's zenoh sessions {} before, {} at the end), sending again in {:.1} s; learner lost batches {} (seq gaps), rejections {:?}; b1 dropped {}, links {}; \
         learned to {:?} at {} env steps, {} updates",
        st.updates,
        t_gone.map(|t| t.as_secs_f64()),
        t_away.as_secs_f64(),
        during.env_steps - c_before.env_steps,
        during.batches_dropped,
        t_back.as_secs_f64(),
        c_away.links,
        c1.links,
        t_sent.as_secs_f64(),
        s.lost_batches,
        s.rejections,
        b1.batches_dropped,
        b1.links,
        s.best_eval_return,
        s.inserted,
        s.updates,
    );
    assert!(lost > 0 && read > 1000, "the WAN emulator lost nothing: read {read}, lost {lost}");
    assert!(t_back < Duration::from_secs(30), "c1 took {t_back:?} to come back");
    assert_eq!(b1.batches_dropped, 0, "b1 (never cut off) dropped batches: the WAN's loss is TCP's to repair");
    assert!(c1.batches_dropped == resumed.batches_dropped, "c1 dropped batches after it was back");
    assert!(
        s.lost_batches >= c1.batches_dropped,
        "the learner counts every batch c1 dropped as lost: lost {} < dropped {}",
        s.lost_batches,
        c1.batches_dropped
    );
    for (reason, n) in &s.rejections {
        assert!(!(reason.starts_with("decode") || reason.starts_with("invalid") || reason.starts_with("key")), "{n} messages rejected as {reason}");
    }
}

#[test]
fn actors_behind_a_site_router_reach_the_learner_only_through_it_and_learn() {
    let _g = serial();
    let dir = temp_dir("multihost-router");
    let pki: PathBuf = dir.join("pki");
    // c1 has its own certificate (held to its own keys by the router), c2 the shared one.
    certs(&pki, &["--actor-id", "c1", "--evaluator-id", "eval", "--shared-actor-cert"]);
    let tls = pki.display().to_string();
    let mut lab = Lab::new();
    let (a, b, c, w) = (lab.host("a"), lab.host("b"), lab.host("c"), lab.host("w"));
    lab.link(&a, "eth0", &format!("{LEARNER_ADDR}/24"), &w, "wa", "10.213.1.254/24");
    lab.link(&b, "eth0", "10.213.2.1/24", &w, "wb", "10.213.2.254/24");
    lab.default_route(&a, "10.213.1.254");
    lab.default_route(&b, "10.213.2.254");
    lab.wan(&w, &["wa", "wb"]);
    // The site LAN: B and C only; C has no route beyond it, and B does not forward.
    lab.link(&b, "eth1", &format!("{ROUTER_SITE_ADDR}/24"), &c, "eth0", "10.213.9.2/24");
    assert!(
        !maxent_tests::netns::try_sh(&["ip", "-n", &c, "route", "get", LEARNER_ADDR]),
        "host C has a route to the learner: the router would not be the only way"
    );
    let mut wan = start_wan(&lab, &w, &["10.213.2.0/24"], &dir);
    let run = "mh-router";
    let mut l = start_learner(&lab, &a, run, &dir, &tls);
    let ep = format!("tls/{LEARNER_ADDR}:7447");
    let mut ev = start_actor(&lab, &a, &ep, run, "eval", &dir, &["--tls", &tls, "--eval"]);
    let router_status = dir.join("router.json");
    let router_args: Vec<String> = [
        "router",
        "--listen",
        &format!("tls/{ROUTER_SITE_ADDR}:7447"),
        "--connect",
        &ep,
        "--tls",
        &tls,
        "--run",
        run,
        "--log-every",
        "1",
        "--status",
        &router_status.display().to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut router = lab.spawn(&b, &bin_dir().join("learner"), &router_args, &dir.join("router.log"), "router");
    let site = format!("tls/{ROUTER_SITE_ADDR}:7447");
    let mut c1 = start_actor(&lab, &c, &site, run, "c1", &dir, &["--tls", &tls, "--envs", "1"]);
    let mut c2 = start_actor(&lab, &c, &site, run, "c2", &dir, &["--tls", &tls, "--envs", "1"]);
    let st = wait_for("the learner lists c1 and c2 (behind the router) and eval, training under way", Duration::from_secs(180), &dir, || {
        learner_status(&dir).filter(|s| ["c1", "c2", "eval"].iter().all(|i| s.actors_alive.iter().any(|x| x == i)) && s.updates > 500)
    });
    eprintln!("learner status: {st:?}");
    let rs: RouterStatus = wait_for("the router reports its sessions", Duration::from_secs(30), &dir, || {
        let r: RouterStatus = serde_json::from_slice(&std::fs::read(&router_status).ok()?).ok()?;
        (r.sessions.get("client").copied().unwrap_or(0) >= 2).then_some(r)
    });
    eprintln!("router sessions: {:?}", rs.sessions);
    assert_eq!(rs.sessions.get("client"), Some(&2), "the router's clients are the two actors: {:?}", rs.sessions);
    assert_eq!(rs.sessions.get("peer").copied().unwrap_or(0) + rs.sessions.get("router").copied().unwrap_or(0), 1, "one session to the learner: {:?}", rs.sessions);
    let s = wait_for("deterministic evaluation return >= 950 with the actors behind a router", Duration::from_secs(900), &dir, || {
        learner_status(&dir).filter(|s| s.best_eval_return.is_some_and(|r| r >= 950.0))
    });
    all_alive(&mut [&mut l, &mut ev, &mut router, &mut c1, &mut c2, &mut wan]);
    let (x1, x2) = (actor_status(&dir, "c1").expect("c1"), actor_status(&dir, "c2").expect("c2"));
    let (read, lost) = wan_counters(&dir);
    eprintln!(
        "router tier: learned to {:?} at {} env steps, {} updates; c1 sent {} batches (policy v{}), c2 sent {} (v{}); learner lost batches {}, rejections {:?}; WAN {read} packets, {lost} lost",
        s.best_eval_return, s.inserted, s.updates, x1.batches_sent, x1.policy_version, x2.batches_sent, x2.policy_version, s.lost_batches, s.rejections
    );
    assert!(x1.batches_sent > 0 && x2.batches_sent > 0 && x1.weights_applied > 0 && x2.weights_applied > 0);
    assert!(lost > 0, "the WAN emulator lost nothing");
    assert_eq!(s.rejected, 0, "nothing from behind the router was rejected: {:?}", s.rejections);
}

/// Across a WAN that delays (50 ± 10 ms each way), loses (1%) and reorders
/// (5% of packets overtake the ones held before them), a lockstep run of 2
/// actors x 2 envs ends after 2000 updates with `learner train --envs 4`'s
/// weights, optimiser state, RNGs and buffer, bit for bit.
#[test]
fn a_lockstep_run_across_the_lossy_wan_equals_learner_train_bit_for_bit() {
    let _g = serial();
    let dir = temp_dir("multihost-lockstep");
    // 401 random env steps, then 500 ticks of 4 envs with the policy copied every 2 ticks: 2000 updates.
    let shared = ["--env", "Hopper-v5", "--hidden", "64,64", "--batch-size", "64", "--start-steps", "401", "--seed", "3", "--threads", "1", "--sync-ticks", "2"];
    let train = dir.join("train");
    let o = Command::new(bin_dir().join("learner"))
        .arg("train")
        .args(shared)
        .args(["--envs", "4", "--steps", "2400", "--eval-every", "0", "--eval-episodes", "1", "--checkpoint-buffer", "--out"])
        .arg(&train)
        .output()
        .expect("learner train");
    assert!(o.status.success(), "learner train --envs 4: {}", String::from_utf8_lossy(&o.stderr));

    let pki: PathBuf = dir.join("pki");
    certs(&pki, &["--actor-id", "b1", "--actor-id", "c1"]);
    let tls = pki.display().to_string();
    let mut lab = Lab::new();
    let (a, b, c, w) = wan_lab(&mut lab);
    let mut wan = start_wan_with(&lab, &w, &["10.213.2.0/24", "10.213.3.0/24"], &dir, &["--reorder", "0.05"]);
    let run = "mh-lockstep";
    let ep = format!("tls/{LEARNER_ADDR}:7447");
    let out = dir.join("learner");
    let mut flags: Vec<&str> = vec!["--tls", &tls];
    flags.extend(shared);
    flags.extend(["--lockstep", "b1,c1", "--lockstep-envs", "2", "--max-updates", "2000", "--checkpoint-buffer", "--checkpoint-every", "0"]);
    let mut l = lab.spawn(&a, &bin_dir().join("learner"), &learner_args(&ep, run, &out, &flags), &dir.join("learner.log"), "learner");
    let mut b1 = start_actor(&lab, &b, &ep, run, "b1", &dir, &["--tls", &tls, "--envs", "2"]);
    let mut c1 = start_actor(&lab, &c, &ep, run, "c1", &dir, &["--tls", &tls, "--envs", "2"]);
    let started = Instant::now();
    wait_for("the lockstep learner stops at --max-updates", Duration::from_secs(900), &dir, || (!l.alive()).then_some(()));
    eprintln!("lockstep across the WAN: 600 ticks of 4 envs, 2000 updates in {:.1} s", started.elapsed().as_secs_f64());
    let (read, lost) = wan_counters(&dir);
    let reordered = wan_counter(&dir)("reordered");
    let resends: u64 = ["b1", "c1"].iter().filter_map(|id| actor_status(&dir, id)).map(|s| s.lockstep_resends).sum();
    b1.kill();
    c1.kill();
    wan.kill();
    let st = learner_status(&out).expect("status.json");
    assert_eq!(st.updates, 2000, "{st:?}");
    assert!(read > 0, "the WAN carried nothing: not in the path");
    assert!(reordered > 0 && lost > 0, "the WAN reordered {reordered} and lost {lost} packets: not the link this test is about");
    eprintln!("the WAN read {read} packets, lost {lost} and reordered {reordered}; the actors resent {resends} batches, {} arrived twice", st.lockstep_duplicates);
    assert!(learner_state(&out) == learner_state(&train), "the lockstep run across the WAN is not learner train --envs 4's");
}
