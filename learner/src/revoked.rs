//! Revoked identities: the actor and evaluator ids listed in `revoked.txt`
//! of the learner's `--tls` directory (one per line, `#` comments), read
//! again whenever the file changes, so cutting off a compromised actor needs
//! no restart. Everything a revoked id sends (transitions, episodes,
//! evaluations, hellos) is refused (`key/revoked`) and its liveliness is
//! ignored. With per-actor certificates an id is a certificate (the access
//! control binds each to its own keys); a shared actor certificate's holders
//! can use any id, so revoking one of theirs stops only that id.
use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::{Mutex, RwLock};
use std::time::SystemTime;

/// The name of the revocation list in a credentials directory.
pub const REVOKED_FILE: &str = "revoked.txt";

/// The revoked ids, and the file they come from.
#[derive(Debug, Default)]
pub struct Revoked {
    path: Option<PathBuf>,
    ids: RwLock<HashSet<String>>,
    /// The file's modification time and length when last read.
    seen: Mutex<Option<(SystemTime, u64)>>,
}

impl Revoked {
    /// Revocations from `path` (read now; a missing file revokes nothing, and may appear later).
    pub fn from_file(path: PathBuf) -> Revoked {
        let r = Revoked { path: Some(path), ..Revoked::default() };
        r.reload();
        r
    }

    /// Whether `id` is revoked.
    pub fn contains(&self, id: &str) -> bool {
        let ids = self.ids.read().unwrap_or_else(|e| e.into_inner());
        !ids.is_empty() && ids.contains(id)
    }

    /// Reads the file again if it changed; returns the number of revoked ids
    /// when it did (`None`: unchanged). A line that is not a valid id is
    /// skipped with a warning; a file that cannot be read keeps the last list.
    pub fn reload(&self) -> Option<usize> {
        let path = self.path.as_ref()?;
        let stamp = std::fs::metadata(path).ok().map(|m| (m.modified().unwrap_or(SystemTime::UNIX_EPOCH), m.len()));
        let mut seen = self.seen.lock().unwrap_or_else(|e| e.into_inner());
        if *seen == stamp {
            return None;
        }
        let text = match (stamp, std::fs::read_to_string(path)) {
            (None, _) => String::new(),
            (Some(_), Ok(t)) => t,
            (Some(_), Err(e)) => {
                tracing::warn!(path = %path.display(), "revocation list unreadable, keeping the last one: {e}");
                return None;
            }
        };
        *seen = stamp;
        let mut ids = HashSet::new();
        for line in text.lines().map(|l| l.split('#').next().unwrap_or("").trim()).filter(|l| !l.is_empty()) {
            match maxent_proto::keys::check_actor_id(line) {
                Ok(()) => {
                    ids.insert(line.to_string());
                }
                Err(e) => tracing::warn!(path = %path.display(), "revocation list: skipped a line: {e}"),
            }
        }
        let n = ids.len();
        *self.ids.write().unwrap_or_else(|e| e.into_inner()) = ids;
        Some(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_revocation_takes_effect_when_the_file_changes() {
        let dir = std::env::temp_dir().join(format!("maxent-revoked-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(REVOKED_FILE);
        let r = Revoked::from_file(path.clone());
        assert!(!r.contains("a1"), "no file: nothing revoked");
        std::fs::write(&path, "a1  # its host was compromised\n\nbad/id\n").unwrap();
        assert_eq!(r.reload(), Some(1));
        assert!(r.contains("a1") && !r.contains("a2"));
        assert_eq!(r.reload(), None, "unchanged");
        std::fs::write(&path, "a2\na3\n").unwrap();
        assert_eq!(r.reload(), Some(2));
        assert!(!r.contains("a1") && r.contains("a3"), "lifted and added");
        std::fs::remove_file(&path).unwrap();
        assert_eq!(r.reload(), Some(0));
        assert!(!r.contains("a2"));
        assert!(!Revoked::default().contains("a1") && Revoked::default().reload().is_none());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
