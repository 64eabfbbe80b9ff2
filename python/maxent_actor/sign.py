"""The learner's signatures (`proto/src/sign.rs`): with the run's
`learner-sign.pub`, `policy`, `control` and `info` payloads the learner did
not sign are refused.

A signed payload is the codec's bytes, `SIG_MAGIC` (4 bytes) and an Ed25519
signature (64 bytes) over `b"maxent-signed-v1\\0" + run + b"\\0" + body`.
"""
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

SIG_MAGIC = b"MXSG"
SIG_LEN = 64
TRAILER = len(SIG_MAGIC) + SIG_LEN
CONTEXT = b"maxent-signed-v1\0"
VERIFYING_KEY_FILE = "learner-sign.pub"


class SignError(ValueError):
    def __init__(self, code, detail):
        super().__init__(f"{code}: {detail}")
        self.code = code


def split(payload):
    """(body, signature) of a payload with a trailer, else None."""
    n = len(payload) - TRAILER
    if n < 0 or payload[n : n + len(SIG_MAGIC)] != SIG_MAGIC:
        return None
    return payload[:n], payload[n + len(SIG_MAGIC) :]


def body_of(payload):
    """A payload's body, any trailer removed unchecked (no public key: the link is trusted)."""
    s = split(payload)
    return payload if s is None else s[0]


class Verifier:
    """The actors' side: the learner's public key, for run `run`."""

    def __init__(self, text, run):
        try:
            raw = bytes.fromhex(text.strip())
        except ValueError as e:
            raise SignError("sig/key", f"{VERIFYING_KEY_FILE}: {e}") from None
        if len(raw) != 32:
            raise SignError("sig/key", f"{VERIFYING_KEY_FILE}: {len(raw)} bytes, an Ed25519 key has 32")
        self.key = Ed25519PublicKey.from_public_bytes(raw)
        self.run = run.encode()

    def open(self, payload):
        """The body of a payload the learner signed, or `SignError`."""
        s = split(payload)
        if s is None:
            raise SignError("sig/missing", "not signed by the learner (no signature trailer)")
        body, sig = s
        try:
            self.key.verify(bytes(sig), CONTEXT + self.run + b"\0" + bytes(body))
        except InvalidSignature:
            raise SignError("sig/bad", "the signature does not verify with the learner's public key") from None
        return body
