//! `learner certs --out DIR`: a run's credentials for mutual TLS.
//!
//! | file | what | who needs it |
//! |---|---|---|
//! | `ca.pem` | the run's certificate authority | everyone |
//! | `ca.key` | its private key (only to issue more certificates: keep it offline) | `learner certs --reuse-ca` |
//! | `learner.pem`, `learner.key` | the learner's certificate (CN `learner`, server and client auth, SANs from `--san`) | the learner host |
//! | `actor-<id>.pem`, `actor-<id>.key` | per-actor certificates (CN `actor-<id>`: that id only) | the actor `--id <id>` |
//! | `evaluator-<id>.pem`, `evaluator-<id>.key` | evaluator certificates (CN `evaluator-<id>`: the only ones that may report evaluations) | the actor `--eval --id <id>` |
//! | `actor.pem`, `actor.key` | only with `--shared-actor-cert`: one certificate for any actor id (its holders can speak for each other; never evaluations) | actor hosts |
//! | `router.pem`, `router.key` | with `--router-san`: a site router's certificate (CN `router`, server and client auth, SANs `router` and each `--router-san`): what the shared actor certificate may do, for the actors behind it | a `learner router` host |
//! | `learner-sign.key` | the learner's Ed25519 signing key (policy, control and info are signed end to end) | the learner host |
//! | `learner-sign.pub` | its public key: actors refuse what it did not sign | actor hosts |
//! | `actor-ids.txt`, `evaluator-ids.txt` | the ids with their own certificate (the learner's access control reads them) | the learner host |
//!
//! Keys are ECDSA P-256 (rustls/ring verifies them), PKCS#8 PEM, written
//! with mode 0600. Nothing here is ever committed or put in an image.
use std::path::{Path, PathBuf};

use rcgen::{BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose as Eku, IsCa, Issuer, KeyPair, KeyUsagePurpose as Ku, PKCS_ECDSA_P256_SHA256};

use maxent_net::{actor_cn, evaluator_cn, ACTOR_CN, ACTOR_IDS_FILE, EVALUATOR_IDS_FILE, LEARNER_CN, ROUTER_CN};

/// What to make.
#[derive(Debug, Clone)]
pub struct CertsConfig {
    /// Output directory.
    pub out: PathBuf,
    /// Names the learner is reached by (DNS names or IP addresses), its certificate's SANs.
    pub learner_names: Vec<String>,
    /// Names a site router (`learner router`) is reached by, its certificate's SANs (besides `router`); none: no router certificate.
    pub router_names: Vec<String>,
    /// Actor ids that get their own certificate.
    pub actor_ids: Vec<String>,
    /// Evaluator ids that get their own certificate (the only ones that may report evaluations).
    pub evaluator_ids: Vec<String>,
    /// Also make the shared actor certificate (`actor.pem`, any actor id: an explicit opt-in).
    pub shared_actor_cert: bool,
    /// Validity of the leaf certificates (learner, routers, actors, evaluators), days.
    pub days: u32,
    /// Validity of a new CA, days (kept by `--reuse-ca`, which re-issues only the leaves).
    pub ca_days: u32,
    /// Issue new leaf certificates with the CA already in `out` (`ca.pem` + `ca.key`) instead of a new CA.
    pub reuse_ca: bool,
    /// Overwrite existing files.
    pub force: bool,
}

/// Errors making credentials.
#[derive(Debug, thiserror::Error)]
pub enum CertsError {
    #[error("certificate: {0}")]
    Rcgen(#[from] rcgen::Error),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{0}")]
    Usage(String),
}

fn write_file(path: &Path, text: &str, private: bool) -> Result<(), CertsError> {
    use std::io::Write;
    let io = |source| CertsError::Io { path: path.to_path_buf(), source };
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(if private { 0o600 } else { 0o644 });
    }
    let mut f = o.open(path).map_err(io)?;
    f.write_all(text.as_bytes()).map_err(io)?;
    f.sync_all().map_err(io)
}

fn validity(p: &mut CertificateParams, days: u32) {
    let now = time::OffsetDateTime::now_utc();
    p.not_before = now - time::Duration::hours(1);
    p.not_after = now + time::Duration::days(days as i64);
}

/// Refuses a configuration before anything is written.
fn check(cfg: &CertsConfig) -> Result<(), CertsError> {
    if cfg.days == 0 || cfg.ca_days == 0 {
        return Err(CertsError::Usage("--days and --ca-days must be at least 1".into()));
    }
    if cfg.days > cfg.ca_days && !cfg.reuse_ca {
        return Err(CertsError::Usage(format!("--days {} outlives the CA (--ca-days {}): a leaf is refused once its CA expires", cfg.days, cfg.ca_days)));
    }
    for id in cfg.actor_ids.iter().chain(&cfg.evaluator_ids) {
        maxent_proto::keys::check_actor_id(id).map_err(|e| CertsError::Usage(e.to_string()))?;
    }
    if cfg.actor_ids.is_empty() && !cfg.shared_actor_cert {
        return Err(CertsError::Usage(
            "name the actors: --actor-id ID for each (one certificate per actor process), or --shared-actor-cert for one certificate every actor shares (its holders can speak for each other: docs/security.md)".into(),
        ));
    }
    std::fs::create_dir_all(&cfg.out).map_err(|source| CertsError::Io { path: cfg.out.clone(), source })?;
    let learner_pem = cfg.out.join("learner.pem");
    if learner_pem.exists() && !cfg.force && !cfg.reuse_ca {
        return Err(CertsError::Usage(format!("{} exists: pass --force to replace the credentials, or --reuse-ca to re-issue certificates under the same CA", learner_pem.display())));
    }
    Ok(())
}

/// The CA that signs the leaves: the one in `out` (`--reuse-ca`), or a new one written there.
fn issuer(cfg: &CertsConfig, written: &mut Vec<PathBuf>) -> Result<Issuer<'static, KeyPair>, CertsError> {
    Ok(if cfg.reuse_ca {
        let read = |n: &str| std::fs::read_to_string(cfg.out.join(n)).map_err(|source| CertsError::Io { path: cfg.out.join(n), source });
        let key = KeyPair::from_pem(&read("ca.key")?)?;
        Issuer::from_ca_cert_pem(&read("ca.pem")?, key)?
    } else {
        let key = KeyPair::generate_for(&PKCS_ECDSA_P256_SHA256)?;
        let mut ca = CertificateParams::new(Vec::<String>::new())?;
        ca.distinguished_name.push(DnType::CommonName, "maxent run CA");
        ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        ca.key_usages = vec![Ku::KeyCertSign, Ku::CrlSign, Ku::DigitalSignature];
        validity(&mut ca, cfg.ca_days);
        let pem = ca.self_signed(&key)?.pem();
        write_file(&cfg.out.join("ca.pem"), &pem, false)?;
        write_file(&cfg.out.join("ca.key"), &key.serialize_pem(), true)?;
        written.extend([cfg.out.join("ca.pem"), cfg.out.join("ca.key")]);
        Issuer::new(ca, key)
    })
}

/// Makes the credentials; returns the files written.
pub fn make(cfg: &CertsConfig) -> Result<Vec<PathBuf>, CertsError> {
    check(cfg)?;
    let mut written = Vec::new();
    let issuer = issuer(cfg, &mut written)?;
    let mut leaf = |name: &str, cn: &str, sans: Vec<String>, ekus: Vec<Eku>| -> Result<(), CertsError> {
        let key = KeyPair::generate_for(&PKCS_ECDSA_P256_SHA256)?;
        let mut p = CertificateParams::new(sans)?;
        p.distinguished_name.push(DnType::CommonName, cn);
        p.key_usages = vec![Ku::DigitalSignature];
        p.extended_key_usages = ekus;
        validity(&mut p, cfg.days);
        let cert = p.signed_by(&key, &issuer)?;
        write_file(&cfg.out.join(format!("{name}.pem")), &cert.pem(), false)?;
        write_file(&cfg.out.join(format!("{name}.key")), &key.serialize_pem(), true)?;
        written.extend([cfg.out.join(format!("{name}.pem")), cfg.out.join(format!("{name}.key"))]);
        Ok(())
    };
    let mut names = vec!["localhost".to_string(), "127.0.0.1".to_string(), LEARNER_CN.to_string()];
    for n in &cfg.learner_names {
        if !names.contains(n) {
            names.push(n.clone());
        }
    }
    leaf("learner", LEARNER_CN, names, vec![Eku::ServerAuth, Eku::ClientAuth])?;
    if cfg.shared_actor_cert {
        leaf("actor", ACTOR_CN, vec![], vec![Eku::ClientAuth])?;
    }
    // Only when asked for: a router certificate can serve actors that dial
    // one of its names, so it names the router hosts only.
    if !cfg.router_names.is_empty() {
        let mut router_names = vec![ROUTER_CN.to_string()];
        for n in &cfg.router_names {
            if !router_names.contains(n) {
                router_names.push(n.clone());
            }
        }
        leaf("router", ROUTER_CN, router_names, vec![Eku::ServerAuth, Eku::ClientAuth])?;
    }
    for id in &cfg.actor_ids {
        let cn = actor_cn(id);
        leaf(&cn, &cn, vec![], vec![Eku::ClientAuth])?;
    }
    for id in &cfg.evaluator_ids {
        let cn = evaluator_cn(id);
        leaf(&cn, &cn, vec![], vec![Eku::ClientAuth])?;
    }
    // The learner's signing key (policy, control and info, end to end): the private half for the learner host, the public half for actor hosts.
    let (private, public) = maxent_proto::sign::generate().map_err(|e| CertsError::Usage(e.to_string()))?;
    for (name, text, private) in [(maxent_proto::sign::SIGNING_KEY_FILE, &private, true), (maxent_proto::sign::VERIFYING_KEY_FILE, &public, false)] {
        write_file(&cfg.out.join(name), text, private)?;
        written.push(cfg.out.join(name));
    }
    for (file, ids) in [(ACTOR_IDS_FILE, &cfg.actor_ids), (EVALUATOR_IDS_FILE, &cfg.evaluator_ids)] {
        let path = cfg.out.join(file);
        let mut text = ids.join("\n");
        if !text.is_empty() {
            text.push('\n');
        }
        write_file(&path, &text, false)?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn makes_a_ca_and_leaves_and_refuses_to_overwrite() {
        let d = std::env::temp_dir().join(format!("maxent-certs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let cfg = CertsConfig {
            out: d.clone(),
            learner_names: vec!["10.0.0.1".into(), "learner.lan".into()],
            router_names: vec!["10.0.9.1".into()],
            actor_ids: vec!["a1".into()],
            evaluator_ids: vec!["e1".into()],
            shared_actor_cert: true,
            days: 30,
            ca_days: 3650,
            reuse_ca: false,
            force: false,
        };
        let files = make(&cfg).unwrap();
        assert_eq!(files.len(), 16);
        for f in ["ca.pem", "learner.pem", "actor.pem", "actor-a1.pem", "evaluator-e1.pem", "router.pem"] {
            assert!(std::fs::read_to_string(d.join(f)).unwrap().starts_with("-----BEGIN CERTIFICATE-----"), "{f}");
        }
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(std::fs::metadata(d.join("learner.key")).unwrap().permissions().mode() & 0o777, 0o600);
        }
        assert_eq!(std::fs::read_to_string(d.join(ACTOR_IDS_FILE)).unwrap(), "a1\n");
        assert_eq!(std::fs::read_to_string(d.join(EVALUATOR_IDS_FILE)).unwrap(), "e1\n");
        assert!(matches!(make(&cfg), Err(CertsError::Usage(_))), "no silent overwrite");
        let ca = std::fs::read_to_string(d.join("ca.pem")).unwrap();
        let old_actor = std::fs::read_to_string(d.join("actor.pem")).unwrap();
        make(&CertsConfig { reuse_ca: true, ..cfg.clone() }).unwrap();
        assert_eq!(std::fs::read_to_string(d.join("ca.pem")).unwrap(), ca, "--reuse-ca keeps the CA");
        assert_ne!(std::fs::read_to_string(d.join("actor.pem")).unwrap(), old_actor, "and re-issues the leaves");
        assert!(make(&CertsConfig { actor_ids: vec!["a/b".into()], force: true, ..cfg.clone() }).is_err());
        // One identity per process by default: no actor named and no opt-in is refused, and no shared certificate is made unasked.
        let e = make(&CertsConfig { actor_ids: vec![], shared_actor_cert: false, force: true, ..cfg.clone() }).unwrap_err();
        assert!(e.to_string().contains("--actor-id") && e.to_string().contains("--shared-actor-cert"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
        make(&CertsConfig { shared_actor_cert: false, ..cfg.clone() }).unwrap();
        assert!(!d.join("actor.pem").exists() && d.join("actor-a1.pem").exists());
        assert!(make(&CertsConfig { days: 4000, force: true, ..cfg }).is_err(), "a leaf may not outlive its CA");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn certificates_in_use_are_checked_for_expiry() {
        use maxent_net::expiry;
        let d = std::env::temp_dir().join(format!("maxent-expiry-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let cfg = CertsConfig {
            out: d.clone(),
            learner_names: vec![],
            router_names: vec![],
            actor_ids: vec!["a1".into()],
            evaluator_ids: vec![],
            shared_actor_cert: false,
            days: 3,
            ca_days: 3650,
            reuse_ca: false,
            force: false,
        };
        make(&cfg).unwrap();
        let now = expiry::now();
        let end = expiry::not_after(&d.join("actor-a1.pem")).unwrap();
        assert!((end - now - 3 * 86_400).abs() < 120, "the leaf lives --days: {}", end - now);
        assert!(expiry::not_after(&d.join("ca.pem")).unwrap() - now > 3000 * 86_400, "the CA lives --ca-days");
        // Within the warning window: allowed, and says how long is left.
        let left = expiry::check(&d, &["ca.pem", "actor-a1.pem"], now).unwrap();
        assert!(left < expiry::WARN_BEFORE.as_secs() as i64 && left > 0);
        // Past it: refused, naming the certificate and the renewal command.
        let e = expiry::check(&d, &["ca.pem", "actor-a1.pem"], now + 4 * 86_400).unwrap_err();
        assert!(e.0.contains("actor-a1.pem expired") && e.0.contains("--reuse-ca"), "{}", e.0);
        // Renewal under the same CA gives a leaf that is valid again.
        make(&CertsConfig { reuse_ca: true, days: 30, ..cfg }).unwrap();
        assert!(expiry::check(&d, &["ca.pem", "actor-a1.pem"], now + 4 * 86_400).is_ok());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
