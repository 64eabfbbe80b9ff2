//! What a run was made by and on: the build (version, commit, dirty tree),
//! the CPU (model, cores, the instruction sets the learner can use), and the
//! settings it resolved. `learner train` writes them into its `meta.json`
//! and appends one line per start or resume to `provenance.jsonl`, so a
//! curve always says which code, machine and flags drew it.
use serde::Serialize;

/// The binary: crate version, git commit and whether its sources differed
/// from that commit (set by `build.rs`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Build {
    /// `CARGO_PKG_VERSION` of maxent-learner.
    pub version: &'static str,
    /// `git rev-parse HEAD` at build time, or "unknown" outside a checkout.
    pub commit: &'static str,
    /// "true" when learner/, proto/, actor/, Cargo.toml or Cargo.lock differed from the commit.
    pub dirty: &'static str,
}

/// This binary's [`Build`].
pub fn build() -> Build {
    Build { version: env!("CARGO_PKG_VERSION"), commit: env!("MAXENT_GIT_COMMIT"), dirty: env!("MAXENT_GIT_DIRTY") }
}

/// The machine a run ran on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Cpu {
    /// `model name` of /proc/cpuinfo (e.g. "Intel(R) Xeon(R) Processor", "AMD EPYC 7B13").
    pub model: String,
    /// `vendor_id`, `cpu family`, `model` and `stepping` of /proc/cpuinfo, as
    /// "AuthenticAMD family 26 model 2 stepping 1": what tells two CPUs apart
    /// where a cloud VM's model name is only "AMD EPYC" (family 25 is Zen 3
    /// or 4, family 26 Zen 5; Intel family 6 model 143 Sapphire Rapids, 207
    /// Emerald Rapids). "unknown" where /proc/cpuinfo does not say.
    pub id: String,
    /// Logical CPUs this process may use.
    pub logical: usize,
    /// Physical cores among them (logical CPUs that are SMT siblings count once).
    pub physical: usize,
    /// Of the instruction sets the fast engine can use, those this CPU has:
    /// `amx-bf16` (with the kernel's permission), `avx512-bf16`, `avx512f`, `avx2`, `fma`.
    pub features: Vec<&'static str>,
}

/// Reads this machine's [`Cpu`].
pub fn cpu() -> Cpu {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let (model, id) = cpu_names(&info);
    let logical = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    Cpu { model, id, logical, physical: physical_cores().unwrap_or(logical).clamp(1, logical), features: features() }
}

/// The first processor's model name and its [`Cpu::id`], from /proc/cpuinfo's text.
fn cpu_names(info: &str) -> (String, String) {
    let field = |name: &str| {
        info.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k.trim() == name).then(|| v.trim().to_string())
        })
    };
    let model = field("model name").unwrap_or_else(|| "unknown".into());
    let id = match (field("vendor_id"), field("cpu family"), field("model")) {
        (Some(vendor), Some(family), Some(number)) => {
            let stepping = field("stepping").map(|s| format!(" stepping {s}")).unwrap_or_default();
            format!("{vendor} family {family} model {number}{stepping}")
        }
        _ => "unknown".into(),
    };
    (model, id)
}

fn features() -> Vec<&'static str> {
    let mut f = Vec::new();
    if crate::nn::bf16::amx_available().is_ok() {
        f.push("amx-bf16");
    }
    if crate::nn::bf16::avx512_bf16_available().is_ok() {
        f.push("avx512-bf16");
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            f.push("avx512f");
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            f.push("avx2");
        }
        if std::arch::is_x86_feature_detected!("fma") {
            f.push("fma");
        }
    }
    f
}

/// Physical cores among the CPUs this process may run on, from sysfs's
/// `thread_siblings_list` (two vCPUs that are hyper-thread siblings share one
/// list). None where sysfs does not say.
pub fn physical_cores() -> Option<usize> {
    let allowed = allowed_cpus()?;
    let mut cores = std::collections::BTreeSet::new();
    for c in allowed {
        let s = std::fs::read_to_string(format!("/sys/devices/system/cpu/cpu{c}/topology/thread_siblings_list")).ok()?;
        cores.insert(s.trim().to_string());
    }
    (!cores.is_empty()).then_some(cores.len())
}

/// The CPUs of this process's affinity mask (`Cpus_allowed_list` of /proc/self/status).
fn allowed_cpus() -> Option<Vec<usize>> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let list = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?.trim().to_string();
    parse_cpu_list(&list)
}

/// Parses a kernel CPU list such as `0-3,6,8-9`.
pub fn parse_cpu_list(list: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in list.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.parse().ok()?, b.parse().ok()?);
                if b < a || b - a > 65_536 {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().ok()?),
        }
    }
    Some(out)
}

/// Seconds since the Unix epoch, as an RFC 3339 UTC timestamp (`2026-12-18T01:02:03Z`).
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    utc(secs)
}

fn utc(secs: u64) -> String {
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_and_timestamps_parse_as_the_kernel_and_rfc_3339_write_them() {
        assert_eq!(parse_cpu_list("0-3,6,8-9"), Some(vec![0, 1, 2, 3, 6, 8, 9]));
        assert_eq!(parse_cpu_list("1"), Some(vec![1]));
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(parse_cpu_list("x"), None);
        assert_eq!(utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc(1_797_552_123), "2026-12-18T00:02:03Z");
    }

    #[test]
    fn the_build_and_the_cpu_are_known() {
        let b = build();
        assert!(b.commit == "unknown" || (b.commit.len() == 40 && b.commit.chars().all(|c| c.is_ascii_hexdigit())), "{b:?}");
        assert!(["true", "false", "unknown"].contains(&b.dirty), "{b:?}");
        let c = cpu();
        assert!(c.physical >= 1 && c.physical <= c.logical, "{c:?}");
        assert!(!c.model.is_empty());
        #[cfg(all(target_os = "linux", target_arch = "x86_64"))]
        assert!(c.id.contains(" family "), "{c:?}");
    }

    #[test]
    fn the_cpu_id_tells_apart_what_the_model_name_does_not() {
        let zen5 = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n\
                    model name\t: AMD EPYC\nstepping\t: 1\nprocessor\t: 1\nvendor_id\t: AuthenticAMD\n";
        assert_eq!(cpu_names(zen5), ("AMD EPYC".into(), "AuthenticAMD family 26 model 2 stepping 1".into()));
        // `model` is not `model name`, whichever comes first.
        let xeon = "vendor_id\t: GenuineIntel\ncpu family\t: 6\nmodel name\t: Intel(R) Xeon(R) Processor\nmodel\t\t: 207\n";
        assert_eq!(cpu_names(xeon), ("Intel(R) Xeon(R) Processor".into(), "GenuineIntel family 6 model 207".into()));
        assert_eq!(cpu_names(""), ("unknown".into(), "unknown".into()));
    }
}
