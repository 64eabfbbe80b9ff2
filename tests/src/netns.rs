//! Throwaway hosts for multi-host tests: Linux network namespaces, each with
//! its own interfaces, addresses and routes, joined by veth links.
//!
//! A [`Lab`] names its namespaces `mxlab<pid>-<name>`, so two test processes
//! never share one, and deletes every namespace it made when it is dropped
//! (also when the test panics), after killing whatever still runs in them.
//! A new `Lab` first removes namespaces of earlier test processes that are
//! no longer running (a test killed with SIGKILL cannot clean up after
//! itself). Traffic stays inside the namespaces: nothing is added to the
//! machine's own network namespace.
//!
//! The WAN between hosts is a router namespace ([`Lab::wan`]) that sends
//! every forwarded packet through the `wan` emulator (`src/bin/wan.rs`):
//! these kernels have no `sch_netem`.
use std::path::Path;
use std::process::{Command, Stdio};

use crate::cluster::Proc;

/// Runs a command, panicking with its output when it fails.
pub fn sh(args: &[&str]) {
    let out = Command::new(args[0]).args(&args[1..]).output().unwrap_or_else(|e| panic!("{}: {e}", args.join(" ")));
    assert!(out.status.success(), "`{}` failed: {}{}", args.join(" "), String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

/// Runs a command; whether it succeeded.
pub fn try_sh(args: &[&str]) -> bool {
    Command::new(args[0]).args(&args[1..]).stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
}

/// Panics, saying what is missing, unless this process can make network
/// namespaces (root with `ip` from iproute2). Never skips.
pub fn require_netns() {
    // SAFETY: geteuid(2) has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    assert!(root, "the multi-host tests make network namespaces and need root (CI runs as root)");
    assert!(try_sh(&["ip", "-V"]), "the multi-host tests need `ip` (Debian's iproute2)");
    assert!(Path::new("/dev/net/tun").exists(), "the multi-host tests need /dev/net/tun for the WAN emulator");
    assert!(try_sh(&["python3", "-c", "pass"]), "the multi-host tests need python3 (to time a TCP handshake inside a namespace)");
}

/// A set of network namespaces made by this process.
pub struct Lab {
    prefix: String,
    made: Vec<String>,
}

fn pid_alive(pid: i32) -> bool {
    // SAFETY: kill(2) with signal 0 only checks that the process exists.
    unsafe { libc::kill(pid, 0) == 0 }
}

fn kill_all_in(ns: &str) {
    let out = Command::new("ip").args(["netns", "pids", ns]).output();
    if let Ok(out) = out {
        for pid in String::from_utf8_lossy(&out.stdout).split_whitespace().filter_map(|p| p.parse::<i32>().ok()) {
            // SAFETY: SIGKILL to a process inside a namespace this test made.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
    }
}

impl Lab {
    /// A new lab; first removes stale `mxlab<pid>-*` namespaces of processes that have exited.
    pub fn new() -> Lab {
        require_netns();
        let out = Command::new("ip").args(["netns", "list"]).output().expect("ip netns list");
        for line in String::from_utf8_lossy(&out.stdout).lines() {
            let name = line.split_whitespace().next().unwrap_or("");
            let Some(rest) = name.strip_prefix("mxlab") else { continue };
            let Some((pid, _)) = rest.split_once('-') else { continue };
            if let Ok(pid) = pid.parse::<i32>() {
                if !pid_alive(pid) {
                    kill_all_in(name);
                    let _ = try_sh(&["ip", "netns", "del", name]);
                }
            }
        }
        Lab { prefix: format!("mxlab{}", std::process::id()), made: vec![] }
    }

    /// Makes namespace `name` (its loopback up); returns its full name.
    pub fn host(&mut self, name: &str) -> String {
        let ns = format!("{}-{name}", self.prefix);
        sh(&["ip", "netns", "add", &ns]);
        self.made.push(ns.clone());
        sh(&["ip", "-n", &ns, "link", "set", "lo", "up"]);
        ns
    }

    /// A veth link between `a` (interface `a_if`, address `a_addr` in CIDR) and `b` (`b_if`, `b_addr`).
    pub fn link(&self, a: &str, a_if: &str, a_addr: &str, b: &str, b_if: &str, b_addr: &str) {
        sh(&["ip", "-n", a, "link", "add", a_if, "type", "veth", "peer", "name", b_if, "netns", b]);
        for (ns, dev, addr) in [(a, a_if, a_addr), (b, b_if, b_addr)] {
            sh(&["ip", "-n", ns, "addr", "add", addr, "dev", dev]);
            sh(&["ip", "-n", ns, "link", "set", dev, "up"]);
        }
    }

    /// Sets a default route in `ns` via `gw`.
    pub fn default_route(&self, ns: &str, gw: &str) {
        sh(&["ip", "-n", ns, "route", "add", "default", "via", gw]);
    }

    /// Turns `ns` into the WAN router between its interfaces `ifaces`: IP
    /// forwarding on, every packet arriving on one of them sent into TUN
    /// device `tun0`, where `wan` (started by the caller with [`Lab::spawn`])
    /// impairs it and hands it back for delivery.
    pub fn wan(&self, ns: &str, ifaces: &[&str]) {
        for (k, v) in [("net.ipv4.ip_forward", "1"), ("net.ipv4.conf.all.rp_filter", "0"), ("net.ipv4.conf.default.rp_filter", "0")] {
            sh(&["ip", "netns", "exec", ns, "sysctl", "-q", "-w", &format!("{k}={v}")]);
        }
        sh(&["ip", "-n", ns, "tuntap", "add", "dev", "tun0", "mode", "tun"]);
        sh(&["ip", "-n", ns, "link", "set", "tun0", "up"]);
        sh(&["ip", "netns", "exec", ns, "sysctl", "-q", "-w", "net.ipv4.conf.tun0.rp_filter=0"]);
        sh(&["ip", "-n", ns, "route", "add", "default", "dev", "tun0", "table", "100"]);
        for i in ifaces {
            sh(&["ip", "netns", "exec", ns, "sysctl", "-q", "-w", &format!("net.ipv4.conf.{i}.rp_filter=0")]);
            sh(&["ip", "-n", ns, "rule", "add", "iif", i, "lookup", "100", "priority", "100"]);
        }
    }

    /// Brings interface `dev` of `ns` up or down (a cable pulled and put back).
    pub fn set_link(&self, ns: &str, dev: &str, up: bool) {
        sh(&["ip", "-n", ns, "link", "set", dev, if up { "up" } else { "down" }]);
    }

    /// Starts `program args...` inside `ns` (`ip netns exec` execs it, so the
    /// returned process is the program itself), logging to `log`.
    pub fn spawn(&self, ns: &str, program: &Path, args: &[String], log: &Path, name: &str) -> Proc {
        let out = std::fs::File::create(log).expect("log file");
        let err = out.try_clone().expect("log file");
        let child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(program)
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .unwrap_or_else(|e| panic!("start {} in {ns}: {e}", program.display()));
        Proc { child, name: name.to_string() }
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        for ns in self.made.iter().rev() {
            kill_all_in(ns);
        }
        for ns in self.made.iter().rev() {
            if !try_sh(&["ip", "netns", "del", ns]) {
                eprintln!("could not delete network namespace {ns}");
            }
        }
    }
}
