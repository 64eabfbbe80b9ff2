//! End-to-end authenticity of what steers the actors: the learner signs
//! `policy`, `control` and `info` with a key of its own (Ed25519,
//! `learner-sign.key`, made by `learner certs`), and actors holding the
//! public key (`learner-sign.pub`) refuse anything it did not sign. A site
//! router, or anything else between them, can drop or delay these messages
//! but cannot forge or alter them: this goes beyond zenoh's hop-by-hop TLS.
//!
//! A signed payload is the codec's bytes followed by a trailer:
//! `SIG_MAGIC` (4 bytes) and the signature (64 bytes) over
//! `"maxent-signed-v1" 0 <run> 0 <body>`, so a message of one run never
//! passes for another's. Replays are the receiver's to refuse (the actor
//! keeps policy versions, control counters and learner epochs monotonic).
use ring::signature::{Ed25519KeyPair, KeyPair, UnparsedPublicKey, ED25519};

/// Marks a signature trailer.
pub const SIG_MAGIC: [u8; 4] = *b"MXSG";
/// Length of an Ed25519 signature.
pub const SIG_LEN: usize = 64;
const TRAILER: usize = SIG_MAGIC.len() + SIG_LEN;
const CONTEXT: &[u8] = b"maxent-signed-v1\0";

/// The learner's private key file in a credentials directory.
pub const SIGNING_KEY_FILE: &str = "learner-sign.key";
/// Its public key, for actor hosts.
pub const VERIFYING_KEY_FILE: &str = "learner-sign.pub";

/// Why a payload is refused (fixed reason codes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SignError {
    #[error("not signed by the learner (no signature trailer)")]
    Missing,
    #[error("the signature does not verify with the learner's public key")]
    Bad,
    #[error("key: {0}")]
    Key(String),
}

impl SignError {
    pub fn code(&self) -> &'static str {
        match self {
            SignError::Missing => "sig/missing",
            SignError::Bad => "sig/bad",
            SignError::Key(_) => "sig/key",
        }
    }
}

fn signed_bytes(run: &str, body: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(CONTEXT.len() + run.len() + 1 + body.len());
    m.extend_from_slice(CONTEXT);
    m.extend_from_slice(run.as_bytes());
    m.push(0);
    m.extend_from_slice(body);
    m
}

/// The learner's signing key.
pub struct Signer {
    key: Ed25519KeyPair,
    run: String,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Signer {{ run: {:?}, public: {} }}", self.run, hex::encode(self.key.public_key().as_ref()))
    }
}

/// A new key pair: (private key file text, public key file text), both hex.
pub fn generate() -> Result<(String, String), SignError> {
    let rng = ring::rand::SystemRandom::new();
    let pkcs8 = Ed25519KeyPair::generate_pkcs8(&rng).map_err(|e| SignError::Key(e.to_string()))?;
    let pair = Ed25519KeyPair::from_pkcs8(pkcs8.as_ref()).map_err(|e| SignError::Key(e.to_string()))?;
    Ok((hex::encode(pkcs8.as_ref()) + "\n", hex::encode(pair.public_key().as_ref()) + "\n"))
}

impl Signer {
    /// From a private key file's text (as [`generate`] writes it), for run `run`.
    pub fn from_text(text: &str, run: &str) -> Result<Signer, SignError> {
        let der = hex::decode(text.trim()).map_err(|e| SignError::Key(format!("{SIGNING_KEY_FILE}: {e}")))?;
        let key = Ed25519KeyPair::from_pkcs8(&der).map_err(|e| SignError::Key(format!("{SIGNING_KEY_FILE}: {e}")))?;
        Ok(Signer { key, run: run.to_string() })
    }

    /// `body` (the codec's bytes) with its signature trailer.
    pub fn sign(&self, mut body: Vec<u8>) -> Vec<u8> {
        let sig = self.key.sign(&signed_bytes(&self.run, &body));
        body.extend_from_slice(&SIG_MAGIC);
        body.extend_from_slice(sig.as_ref());
        body
    }
}

/// The actors' side: the learner's public key.
#[derive(Debug, Clone)]
pub struct Verifier {
    public: Vec<u8>,
    run: String,
}

impl Verifier {
    /// From a public key file's text (hex, 32 bytes), for run `run`.
    pub fn from_text(text: &str, run: &str) -> Result<Verifier, SignError> {
        let public = hex::decode(text.trim()).map_err(|e| SignError::Key(format!("{VERIFYING_KEY_FILE}: {e}")))?;
        if public.len() != 32 {
            return Err(SignError::Key(format!("{VERIFYING_KEY_FILE}: {} bytes, an Ed25519 key has 32", public.len())));
        }
        Ok(Verifier { public, run: run.to_string() })
    }

    /// The body of a payload the learner signed, or why not.
    pub fn open<'a>(&self, bytes: &'a [u8]) -> Result<&'a [u8], SignError> {
        let (body, sig) = split(bytes).ok_or(SignError::Missing)?;
        UnparsedPublicKey::new(&ED25519, &self.public).verify(&signed_bytes(&self.run, body), sig).map_err(|_| SignError::Bad)
            .map(|_| body)
    }
}

/// A payload's body and signature, if it has a trailer.
fn split(bytes: &[u8]) -> Option<(&[u8], &[u8])> {
    let n = bytes.len().checked_sub(TRAILER)?;
    (bytes[n..n + SIG_MAGIC.len()] == SIG_MAGIC).then(|| (&bytes[..n], &bytes[n + SIG_MAGIC.len()..]))
}

/// A payload's body, with any signature trailer removed unchecked (for a
/// receiver without the learner's public key: it trusts its link instead).
pub fn body_of(bytes: &[u8]) -> &[u8] {
    split(bytes).map_or(bytes, |(b, _)| b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_learners_key_over_this_runs_bytes_verifies() {
        let (private, public) = generate().unwrap();
        let signer = Signer::from_text(&private, "r1").unwrap();
        let verifier = Verifier::from_text(&public, "r1").unwrap();
        let body = crate::codec::encode(&crate::Message::Hello(crate::msg::Hello { actor_id: "a".into(), n_envs: 1, eval: false }));
        let signed = signer.sign(body.clone());
        assert_eq!(verifier.open(&signed), Ok(&body[..]));
        assert_eq!(body_of(&signed), &body[..]);
        assert_eq!(body_of(&body), &body[..], "an unsigned payload is its own body");
        assert_eq!(verifier.open(&body), Err(SignError::Missing));
        let mut tampered = signed.clone();
        tampered[7] ^= 1;
        assert_eq!(verifier.open(&tampered), Err(SignError::Bad), "one bit of the body");
        let (_, other_public) = generate().unwrap();
        assert_eq!(Verifier::from_text(&other_public, "r1").unwrap().open(&signed), Err(SignError::Bad), "another key");
        assert_eq!(Verifier::from_text(&public, "r2").unwrap().open(&signed), Err(SignError::Bad), "another run");
        assert!(Verifier::from_text("abcd", "r1").is_err() && Signer::from_text("zz", "r1").is_err());
        assert_eq!(SignError::Bad.code(), "sig/bad");
    }
}
