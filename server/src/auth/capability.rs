//! Zenoh capabilities: what a tool puts in a Zenoh selector instead of an API token.
//!
//! A query's selector is seen by every queryable it is routed to, a rogue participant's
//! too; an API token there is an account handed over. A capability instead is short-lived
//! ([`TTL_MS`]), bound to one user, one experiment and its rig, and good for reading that
//! record and its samples only: a participant that sees it learns what the query asked
//! for anyway, for ten minutes at most. It is minted over HTTP
//! (`POST /api/v1/zenoh/capabilities`), stateless (an HMAC under this gateway's secret,
//! `zenoh-capability.key` in the data directory, 0600), and comes with a reply key: the
//! gateway signs each answer with it (the reply's attachment, HMAC-SHA256 hex), and a
//! client that checks the attachment can tell the gateway's answer from a forgery, since
//! the key never travels over Zenoh.

use std::path::Path;

use hmac::{Hmac, Mac};
use sha2::Sha256;

/// How long a capability is good for.
pub const TTL_MS: i64 = 10 * 60 * 1000;
/// The secret's file in the data directory.
pub const KEY_FILE: &str = "zenoh-capability.key";

/// What a capability grants.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claims {
    pub user_id: i64,
    pub experiment: i64,
    pub rig: String,
    pub expires_ms: i64,
}

/// A capability as minted: the string for selectors and the key that checks replies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Minted {
    pub capability: String,
    pub reply_key: String,
    pub expires_ms: i64,
}

/// This gateway's capability secret.
pub struct Capabilities {
    secret: Vec<u8>,
}

impl std::fmt::Debug for Capabilities {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Capabilities(..)")
    }
}

fn mac(key: &[u8], parts: &[&[u8]]) -> Vec<u8> {
    let mut m = Hmac::<Sha256>::new_from_slice(key).expect("HMAC takes a key of any length");
    for p in parts {
        m.update(p);
        m.update(b"\n");
    }
    m.finalize().into_bytes().to_vec()
}

impl Capabilities {
    /// The secret of the gateway whose data directory is `dir`: read, or made (32 random
    /// bytes, hex, 0600) on the first start.
    pub fn open(dir: &Path) -> std::io::Result<Self> {
        let path = dir.join(KEY_FILE);
        if let Ok(text) = std::fs::read_to_string(&path) {
            if let Ok(secret) = hex::decode(text.trim()) {
                if secret.len() >= 32 {
                    return Ok(Self { secret });
                }
            }
        }
        let secret: [u8; 32] = rand::random();
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let tmp = dir.join(format!("{KEY_FILE}.partial"));
        let _ = std::fs::remove_file(&tmp);
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&tmp)?;
        f.write_all(hex::encode(secret).as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, &path)?;
        Ok(Self { secret: secret.to_vec() })
    }

    /// A secret for tests.
    #[cfg(test)]
    pub fn with_secret(secret: &[u8]) -> Self {
        Self { secret: secret.to_vec() }
    }

    /// A capability for `user_id` to read `experiment` on `rig`, from `now_ms` on.
    pub fn mint(&self, user_id: i64, experiment: i64, rig: &str, now_ms: i64) -> Minted {
        let expires_ms = now_ms + TTL_MS;
        let body = format!("{user_id}.{experiment}.{rig}.{expires_ms}");
        let m = hex::encode(mac(&self.secret, &[b"cap", body.as_bytes()]));
        let capability = format!("c1.{body}.{m}");
        let reply_key = hex::encode(self.reply_key(&capability));
        Minted { capability, reply_key, expires_ms }
    }

    /// The key that signs the replies to a query with `capability`.
    fn reply_key(&self, capability: &str) -> Vec<u8> {
        mac(&self.secret, &[b"reply-key", capability.as_bytes()])
    }

    /// The attachment of a reply `payload` to the query `selector` (`KEY?PARAMETERS`, as the
    /// query carried it) with `capability`: HMAC-SHA256, under the reply key (its hex digits
    /// decoded), of the selector, a newline and the payload; hex. The selector is in it so
    /// that a genuine answer to one query (the first page, the record) cannot be passed off
    /// as the answer to another by a participant that saw the capability.
    pub fn sign_reply(&self, capability: &str, selector: &str, payload: &[u8]) -> String {
        let mut m =
            Hmac::<Sha256>::new_from_slice(&self.reply_key(capability)).expect("HMAC takes a key of any length");
        m.update(selector.as_bytes());
        m.update(b"\n");
        m.update(payload);
        hex::encode(m.finalize().into_bytes())
    }

    /// What `capability` grants at `now_ms`, or why it grants nothing.
    pub fn check(&self, capability: &str, now_ms: i64) -> Result<Claims, String> {
        let bad = || "cap: not a capability of this gateway (POST /api/v1/zenoh/capabilities makes one)".to_string();
        let rest = capability.strip_prefix("c1.").ok_or_else(bad)?;
        let (body, m) = rest.rsplit_once('.').ok_or_else(bad)?;
        let want = mac(&self.secret, &[b"cap", body.as_bytes()]);
        let got = hex::decode(m).map_err(|_| bad())?;
        if !crate::auth::secret::same(&got, &want) {
            return Err(bad());
        }
        // Rig ids have no '.' ([A-Za-z0-9_-], config/load.rs): four fields exactly.
        let f: Vec<&str> = body.split('.').collect();
        let [user, experiment, rig, expires] = f.as_slice() else { return Err(bad()) };
        let claims = Claims {
            user_id: user.parse().map_err(|_| bad())?,
            experiment: experiment.parse().map_err(|_| bad())?,
            rig: rig.to_string(),
            expires_ms: expires.parse().map_err(|_| bad())?,
        };
        if claims.expires_ms <= now_ms {
            return Err(format!(
                "cap: expired {} s ago; mint a new one (POST /api/v1/zenoh/capabilities)",
                (now_ms - claims.expires_ms) / 1000
            ));
        }
        Ok(claims)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_capability_grants_one_record_for_a_while_and_signs_its_replies() {
        let c = Capabilities::with_secret(b"0123456789abcdef0123456789abcdef");
        let m = c.mint(3, 17, "arm-1", 1_000);
        let claims = c.check(&m.capability, 2_000).unwrap();
        assert_eq!(claims, Claims { user_id: 3, experiment: 17, rig: "arm-1".into(), expires_ms: 1_000 + TTL_MS });
        assert!(c.check(&m.capability, 1_000 + TTL_MS).unwrap_err().contains("expired"));
        // Altered, or another gateway's: refused.
        let other = Capabilities::with_secret(b"another gateway's secret, 32 byt");
        assert!(other.check(&m.capability, 2_000).is_err());
        let raised = m.capability.replacen("c1.3.", "c1.1.", 1);
        assert!(c.check(&raised, 2_000).is_err());
        assert!(c.check("rgw_0000", 2_000).is_err());
        // The reply key signs the selector and the payload; a client checks with it (as
        // Python's hmac module would). Another query's answer does not pass.
        let sel = format!("lab/rigs/sim/experiments/3?cap={}", m.capability);
        let sig = c.sign_reply(&m.capability, &sel, b"{}");
        let mut h = Hmac::<Sha256>::new_from_slice(&hex::decode(&m.reply_key).unwrap()).unwrap();
        h.update(format!("{sel}\n{{}}").as_bytes());
        assert_eq!(sig, hex::encode(h.finalize().into_bytes()));
        assert_ne!(sig, other.sign_reply(&m.capability, &sel, b"{}"));
        assert_ne!(sig, c.sign_reply(&m.capability, &format!("{sel};offset=0"), b"{}"));
    }
}
