//! `wan`: a userspace `tc netem` for the multi-host tests.
//!
//! The test machines' kernels have no `sch_netem` (and no other delaying
//! qdisc), so the WAN between the test's network namespaces is emulated
//! here, at the packet level, the way netem does it: a router namespace
//! sends every forwarded IPv4 packet into a TUN device (policy routing by
//! incoming interface, `tests/src/netns.rs`); this program reads each packet,
//! drops it with probability `loss`, holds it for `delay ± jitter` (uniform)
//! and writes it back, and the kernel forwards it on to its destination.
//!
//! Unlike netem's default, jitter never reorders packets of one direction of
//! one rule (a packet leaves no earlier than the one before it), as on a
//! real path. `--reorder P` reorders as netem's `reorder P` does: an
//! impaired packet is, with probability P, sent at once, overtaking the
//! packets held before it. Like netem, the queue holds at most `--limit`
//! packets; a packet arriving at a full queue is dropped and counted.
//!
//! ```text
//! wan --dev tun0 --seed 1 --impair 10.213.2.0/24:50:10:0.01 [--impair ...] [--limit 1000] [--reorder 0.05]
//! ```
//!
//! A packet is impaired by the first rule whose subnet holds its source or
//! its destination; other packets pass at once. Counters go to stderr every
//! 5 s and when the process ends.
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::net::Ipv4Addr;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One impairment: packets to or from `net/prefix`.
#[derive(Debug, Clone, Copy)]
struct Rule {
    net: u32,
    mask: u32,
    /// One-way delay, seconds.
    delay: f64,
    /// Uniform jitter half-width, seconds.
    jitter: f64,
    /// Loss probability in [0, 1].
    loss: f64,
}

fn parse_rule(s: &str) -> Result<Rule> {
    let parts: Vec<&str> = s.split(':').collect();
    let [net, delay, jitter, loss] = parts[..] else { bail!("--impair {s:?}: expected SUBNET/PREFIX:DELAY_MS:JITTER_MS:LOSS") };
    let (addr, prefix) = net.split_once('/').with_context(|| format!("--impair {s:?}: the subnet needs a /prefix"))?;
    let addr: Ipv4Addr = addr.parse().with_context(|| format!("--impair {s:?}: bad address"))?;
    let prefix: u32 = prefix.parse().with_context(|| format!("--impair {s:?}: bad prefix"))?;
    if prefix > 32 {
        bail!("--impair {s:?}: prefix > 32");
    }
    let mask = if prefix == 0 { 0 } else { u32::MAX << (32 - prefix) };
    let ms = |v: &str, what: &str| -> Result<f64> {
        let x: f64 = v.parse().with_context(|| format!("--impair {s:?}: bad {what}"))?;
        if !(x.is_finite() && (0.0..=60_000.0).contains(&x)) {
            bail!("--impair {s:?}: {what} must be 0-60000 ms");
        }
        Ok(x / 1000.0)
    };
    let (delay, jitter) = (ms(delay, "delay")?, ms(jitter, "jitter")?);
    if jitter > delay {
        bail!("--impair {s:?}: jitter larger than the delay");
    }
    let loss: f64 = loss.parse().with_context(|| format!("--impair {s:?}: bad loss"))?;
    if !(0.0..=1.0).contains(&loss) {
        bail!("--impair {s:?}: loss must be in [0, 1]");
    }
    Ok(Rule { net: u32::from(addr) & mask, mask, delay, jitter, loss })
}

struct Args {
    dev: String,
    seed: u64,
    limit: usize,
    rules: Vec<Rule>,
    /// Probability that an impaired packet overtakes the held ones.
    reorder: f64,
}

fn parse_args() -> Result<Args> {
    let mut a = Args { dev: String::new(), seed: 0, limit: 1000, rules: vec![], reorder: 0.0 };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--dev" => a.dev = val()?,
            "--seed" => a.seed = val()?.parse().context("--seed")?,
            "--limit" => a.limit = val()?.parse().context("--limit")?,
            "--impair" => a.rules.push(parse_rule(&val()?)?),
            "--reorder" => {
                a.reorder = val()?.parse().context("--reorder")?;
                if !(0.0..=1.0).contains(&a.reorder) {
                    bail!("--reorder must be in [0, 1]");
                }
            }
            other => bail!("unknown argument {other:?}"),
        }
    }
    if a.dev.is_empty() || a.dev.len() > 15 {
        bail!("--dev NAME (at most 15 bytes) is required");
    }
    Ok(a)
}

/// Attaches to TUN device `name` (made beforehand with `ip tuntap add dev NAME mode tun`).
fn open_tun(name: &str) -> Result<OwnedFd> {
    const TUNSETIFF: libc::c_ulong = 0x4004_54ca;
    #[repr(C)]
    struct IfReq {
        name: [u8; 16],
        flags: libc::c_short,
        _pad: [u8; 22],
    }
    // SAFETY: open(2) of a fixed NUL-terminated path.
    let fd = unsafe { libc::open(c"/dev/net/tun".as_ptr(), libc::O_RDWR | libc::O_CLOEXEC) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error()).context("open /dev/net/tun");
    }
    // SAFETY: fd is a fresh descriptor we own.
    let fd = unsafe { OwnedFd::from_raw_fd(fd) };
    let mut req = IfReq { name: [0; 16], flags: (libc::IFF_TUN | libc::IFF_NO_PI) as libc::c_short, _pad: [0; 22] };
    req.name[..name.len()].copy_from_slice(name.as_bytes());
    // SAFETY: TUNSETIFF reads and writes one struct ifreq (40 bytes), which `req` is.
    if unsafe { libc::ioctl(fd.as_raw_fd(), TUNSETIFF as _, &mut req) } < 0 {
        return Err(std::io::Error::last_os_error()).with_context(|| format!("TUNSETIFF {name}"));
    }
    Ok(fd)
}

#[derive(Default)]
struct Counters {
    read: AtomicU64,
    written: AtomicU64,
    lost: AtomicU64,
    overflow: AtomicU64,
    reordered: AtomicU64,
}

struct Queue {
    heap: Mutex<BinaryHeap<Reverse<(Instant, u64, Vec<u8>)>>>,
    ready: Condvar,
}

fn report(c: &Counters) {
    eprintln!(
        "wan: read {} written {} lost {} overflow {} reordered {}",
        c.read.load(Ordering::Relaxed),
        c.written.load(Ordering::Relaxed),
        c.lost.load(Ordering::Relaxed),
        c.overflow.load(Ordering::Relaxed),
        c.reordered.load(Ordering::Relaxed)
    );
}

fn main() -> Result<()> {
    let args = parse_args()?;
    let fd = Arc::new(open_tun(&args.dev)?);
    let counters = Arc::new(Counters::default());
    let queue = Arc::new(Queue { heap: Mutex::new(BinaryHeap::new()), ready: Condvar::new() });
    eprintln!("wan: on {} with {} rule(s), seed {}", args.dev, args.rules.len(), args.seed);

    // Writer: sends each packet when it is due.
    {
        let (fd, queue, counters) = (fd.clone(), queue.clone(), counters.clone());
        std::thread::spawn(move || loop {
            let mut heap = queue.heap.lock().unwrap_or_else(|e| e.into_inner());
            let now = Instant::now();
            match heap.peek() {
                None => drop(queue.ready.wait(heap)),
                Some(Reverse((due, _, _))) if *due > now => {
                    let wait = *due - now;
                    drop(queue.ready.wait_timeout(heap, wait));
                }
                Some(_) => {
                    let Some(Reverse((_, _, pkt))) = heap.pop() else { continue };
                    drop(heap);
                    // SAFETY: writes pkt.len() bytes from a live buffer to our descriptor.
                    let n = unsafe { libc::write(fd.as_raw_fd(), pkt.as_ptr().cast(), pkt.len()) };
                    if n >= 0 {
                        counters.written.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        });
    }
    {
        let counters = counters.clone();
        std::thread::spawn(move || loop {
            std::thread::sleep(Duration::from_secs(5));
            report(&counters);
        });
    }

    // Reader: classify, lose, delay.
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    // The last due time per (rule, direction): no reordering within one.
    let mut last = vec![Instant::now(); args.rules.len() * 2];
    let mut buf = vec![0u8; 65536];
    let mut seq = 0u64;
    loop {
        // SAFETY: reads at most buf.len() bytes into our buffer.
        let n = unsafe { libc::read(fd.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            report(&counters);
            return Err(e).context("read from the TUN device");
        }
        let pkt = &buf[..n as usize];
        counters.read.fetch_add(1, Ordering::Relaxed);
        let now = Instant::now();
        let mut due = now;
        if pkt.len() >= 20 && pkt[0] >> 4 == 4 {
            let src = u32::from_be_bytes([pkt[12], pkt[13], pkt[14], pkt[15]]);
            let dst = u32::from_be_bytes([pkt[16], pkt[17], pkt[18], pkt[19]]);
            let hit = args.rules.iter().enumerate().find_map(|(i, r)| {
                if src & r.mask == r.net {
                    Some((i * 2, r))
                } else if dst & r.mask == r.net {
                    Some((i * 2 + 1, r))
                } else {
                    None
                }
            });
            if let Some((slot, r)) = hit {
                if r.loss > 0.0 && rng.random::<f64>() < r.loss {
                    counters.lost.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                if args.reorder > 0.0 && rng.random::<f64>() < args.reorder && now < last[slot] {
                    // Sent at once, ahead of the packets held before it.
                    counters.reordered.fetch_add(1, Ordering::Relaxed);
                } else {
                    let d = r.delay + if r.jitter > 0.0 { rng.random_range(-r.jitter..=r.jitter) } else { 0.0 };
                    due = (now + Duration::from_secs_f64(d.max(0.0))).max(last[slot]);
                    last[slot] = due;
                }
            }
        }
        let mut heap = queue.heap.lock().unwrap_or_else(|e| e.into_inner());
        if heap.len() >= args.limit {
            counters.overflow.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        seq += 1;
        heap.push(Reverse((due, seq, pkt.to_vec())));
        drop(heap);
        queue.ready.notify_one();
    }
}
