//! The signed envelope a gateway puts around a request it forwards for one of its users:
//! who the caller is (name, role), which gateway vouches for them, when, a nonce, and the
//! request itself, with an HMAC-SHA256 over all of it keyed by the fleet credential that
//! every gateway of the lab is configured with (`[fleet] credential`). The owner of the rig
//! acts on the caller's behalf only if the MAC is right, the envelope names it (its fleet
//! name and the rig) as the destination, is fresh (30 s either way) and its nonce unseen;
//! anyone without the credential (a Zenoh tool, a gateway of another lab) cannot make one,
//! and a captured one cannot be replayed: not to its destination (the nonce), not to any
//! other gateway of the fleet (the destination).
//!
//! What travels back is signed too: the owner's answer carries an HMAC over the request's
//! nonce and the answer ([`answer_mac`]), a rig's descriptor one over the rig and the
//! descriptor ([`descriptor_mac`]), each as the reply's Zenoh attachment (hex). A rogue
//! participant that answers in a gateway's place, or describes a rig of its own, is not
//! believed.

use std::collections::VecDeque;
use std::sync::Mutex;

use hmac::{Hmac, Mac};
use serde::{Deserialize, Serialize};
use sha2::Sha256;

use crate::auth::Role;

/// How far an envelope's time may be from the owner's clock.
pub const MAX_SKEW_MS: i64 = 30_000;
/// Nonces remembered against replay (more than a fleet sends in the skew window).
const NONCES: usize = 65_536;

/// Who asks, as the forwarding gateway vouches: the wire form of its
/// [`Principal`](crate::auth::Principal), which the owner turns back into one under its own
/// rules (`http/fleet.rs`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Vouched {
    pub name: String,
    pub role: Role,
    /// The forwarding gateway's fleet name.
    pub via: String,
}

/// Where an envelope goes: it is opened there only.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Destination {
    /// The owning gateway's fleet name (its descriptor's `gateway`).
    pub gateway: String,
    pub rig: String,
}

/// A forwarded request: what is signed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    pub caller: Vouched,
    pub to: Destination,
    /// Unix milliseconds when it was made.
    pub at_ms: i64,
    /// 16 random bytes, hex.
    pub nonce: String,
    /// What is asked: `submit`, `get`, `samples`.
    pub op: String,
    /// The request (e.g. the experiment request), as JSON.
    pub body: serde_json::Value,
}

/// An envelope and its MAC, as sent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Signed {
    pub envelope: Envelope,
    /// HMAC-SHA256 of the envelope's JSON, hex.
    pub mac: String,
}

/// Why an envelope is refused (said to the sender; the owner logs it too).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error("not a fleet envelope: {0}")]
    Malformed(String),
    #[error("the fleet credential does not match: the request was not made by a gateway of this fleet")]
    BadMac,
    #[error("the envelope is {0} ms from this gateway's clock (at most {MAX_SKEW_MS} ms): check the clocks")]
    Stale(i64),
    #[error("the envelope was already used (replayed)")]
    Replayed,
    #[error("this gateway has no fleet credential: it accepts no forwarded requests")]
    NoCredential,
    #[error("the envelope is for gateway {0:?}, rig {1:?}: not this one")]
    Misdirected(String, String),
}

fn mac_of(key: &[u8], bytes: &[u8]) -> Hmac<Sha256> {
    let mut m = Hmac::<Sha256>::new_from_slice(key).expect("HMAC takes a key of any length");
    m.update(bytes);
    m
}

/// Signs `envelope` with `credential`; the bytes to send.
pub fn seal(credential: &[u8], envelope: Envelope) -> Vec<u8> {
    let bytes = serde_json::to_vec(&envelope).unwrap_or_default();
    let mac = hex::encode(mac_of(credential, &bytes).finalize().into_bytes());
    serde_json::to_vec(&Signed { envelope, mac }).unwrap_or_default()
}

/// A new envelope from `caller` to `to` for `op` with `body`, made now.
pub fn envelope(caller: Vouched, to: Destination, op: &str, body: serde_json::Value) -> Envelope {
    let nonce: [u8; 16] = rand::random();
    Envelope { caller, to, at_ms: crate::time::now_ms(), nonce: hex::encode(nonce), op: op.into(), body }
}

/// The MAC (hex) of `bytes` of kind `tag` about `subject`: each kind keyed apart, so one
/// kind's MAC is never another's.
fn tagged_mac(credential: &[u8], tag: &[u8], subject: &str, bytes: &[u8]) -> String {
    let mut m = mac_of(credential, tag);
    m.update(b"\n");
    m.update(subject.as_bytes());
    m.update(b"\n");
    m.update(bytes);
    hex::encode(m.finalize().into_bytes())
}

/// The MAC (hex) of an owner's answer `bytes` to the request with `nonce`.
pub fn answer_mac(credential: &[u8], nonce: &str, bytes: &[u8]) -> String {
    tagged_mac(credential, b"answer", nonce, bytes)
}

/// The MAC (hex) of rig `rig`'s descriptor `bytes`.
pub fn descriptor_mac(credential: &[u8], rig: &str, bytes: &[u8]) -> String {
    tagged_mac(credential, b"descriptor", rig, bytes)
}

/// Whether `mac` (hex) is `expected` (hex), in constant time.
pub fn mac_matches(mac: &[u8], expected: &str) -> bool {
    crate::auth::secret::same(mac, expected.as_bytes())
}

/// The owner's side: checks envelopes against the credential, the clock and the nonces seen.
#[derive(Debug)]
pub struct Verifier {
    credential: Option<Vec<u8>>,
    seen: Mutex<VecDeque<String>>,
}

impl Verifier {
    pub fn new(credential: Option<Vec<u8>>) -> Self {
        Self { credential, seen: Mutex::new(VecDeque::new()) }
    }

    /// The envelope in `bytes` if it is genuine, addressed to gateway `me` and one of
    /// `rigs`, fresh and new, at `now_ms`.
    pub fn open(&self, bytes: &[u8], me: &str, rigs: &[String], now_ms: i64) -> Result<Envelope, Refused> {
        let key = self.credential.as_deref().ok_or(Refused::NoCredential)?;
        let s: Signed = serde_json::from_slice(bytes).map_err(|e| Refused::Malformed(e.to_string()))?;
        let mac = hex::decode(&s.mac).map_err(|_| Refused::BadMac)?;
        let signed = serde_json::to_vec(&s.envelope).unwrap_or_default();
        // Constant-time comparison (hmac's verify).
        mac_of(key, &signed).verify_slice(&mac).map_err(|_| Refused::BadMac)?;
        let to = &s.envelope.to;
        if to.gateway != me || !rigs.contains(&to.rig) {
            return Err(Refused::Misdirected(to.gateway.clone(), to.rig.clone()));
        }
        let skew = now_ms - s.envelope.at_ms;
        if skew.abs() > MAX_SKEW_MS {
            return Err(Refused::Stale(skew));
        }
        let mut seen = self.seen.lock().expect("nonces");
        if seen.contains(&s.envelope.nonce) {
            return Err(Refused::Replayed);
        }
        if seen.len() == NONCES {
            seen.pop_front();
        }
        seen.push_back(s.envelope.nonce.clone());
        Ok(s.envelope)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn caller() -> Vouched {
        Vouched { name: "ana".into(), role: Role::Student, via: "gw-a".into() }
    }

    fn to() -> Destination {
        Destination { gateway: "gw-b".into(), rig: "arm2".into() }
    }

    fn rigs() -> Vec<String> {
        vec!["arm2".into()]
    }

    #[test]
    fn a_sealed_envelope_opens_once_with_the_same_credential() {
        let v = Verifier::new(Some(b"lab secret".to_vec()));
        let e = envelope(caller(), to(), "submit", serde_json::json!({"rig": "arm2"}));
        let bytes = seal(b"lab secret", e.clone());
        // Another gateway of the fleet, with its own nonces, refuses it: not its envelope.
        let other = Verifier::new(Some(b"lab secret".to_vec()));
        assert_eq!(
            other.open(&bytes, "gw-c", &rigs(), e.at_ms),
            Err(Refused::Misdirected("gw-b".into(), "arm2".into()))
        );
        assert!(matches!(v.open(&bytes, "gw-b", &["arm3".into()], e.at_ms), Err(Refused::Misdirected(..))));
        assert_eq!(v.open(&bytes, "gw-b", &rigs(), e.at_ms + 100), Ok(e.clone()));
        assert_eq!(v.open(&bytes, "gw-b", &rigs(), e.at_ms + 200), Err(Refused::Replayed));
        assert_eq!(
            v.open(&seal(b"lab secret", e.clone()), "gw-b", &rigs(), e.at_ms + MAX_SKEW_MS + 1),
            Err(Refused::Stale(30_001))
        );
        // Answers and descriptors: the MAC binds the bytes to the request and the rig.
        let a = answer_mac(b"lab secret", &e.nonce, b"{}");
        assert!(mac_matches(a.as_bytes(), &answer_mac(b"lab secret", &e.nonce, b"{}")));
        assert!(!mac_matches(a.as_bytes(), &answer_mac(b"lab secret", "another nonce", b"{}")));
        assert!(!mac_matches(a.as_bytes(), &answer_mac(b"guess", &e.nonce, b"{}")));
        let d = descriptor_mac(b"lab secret", "arm2", b"{}");
        assert!(!mac_matches(d.as_bytes(), &descriptor_mac(b"lab secret", "evil", b"{}")));
    }

    #[test]
    fn a_forged_or_altered_envelope_is_refused() {
        let v = Verifier::new(Some(b"lab secret".to_vec()));
        let e = envelope(caller(), to(), "submit", serde_json::json!({}));
        assert_eq!(v.open(&seal(b"guess", e.clone()), "gw-b", &rigs(), e.at_ms), Err(Refused::BadMac));
        // A genuine envelope with the role raised, or sent elsewhere, after signing.
        let mut s: Signed = serde_json::from_slice(&seal(b"lab secret", e.clone())).unwrap();
        s.envelope.caller.role = Role::Admin;
        assert_eq!(v.open(&serde_json::to_vec(&s).unwrap(), "gw-b", &rigs(), e.at_ms), Err(Refused::BadMac));
        let mut s: Signed = serde_json::from_slice(&seal(b"lab secret", e.clone())).unwrap();
        s.envelope.to.gateway = "gw-c".into();
        assert_eq!(v.open(&serde_json::to_vec(&s).unwrap(), "gw-c", &rigs(), e.at_ms), Err(Refused::BadMac));
        assert!(matches!(v.open(b"{}", "gw-b", &rigs(), e.at_ms), Err(Refused::Malformed(_))));
        assert_eq!(
            Verifier::new(None).open(&seal(b"x", e.clone()), "gw-b", &rigs(), e.at_ms),
            Err(Refused::NoCredential)
        );
    }
}
