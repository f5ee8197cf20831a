//! Secrets: Argon2id password hashes (OWASP parameters: 19 MiB, 2 passes, 1 lane), and
//! tokens, session cookies and one-time codes as 32 random bytes stored only as SHA-256
//! (they are high-entropy, so a fast hash is enough and lookups stay cheap), compared in
//! constant time.

use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::{Algorithm, Argon2, Params, Version};
use rand::RngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

fn argon() -> Argon2<'static> {
    Argon2::new(Algorithm::Argon2id, Version::V0x13, Params::new(19 * 1024, 2, 1, None).expect("argon2 parameters"))
}

/// The PHC string of `password` (slow on purpose: call it off the async runtime).
pub fn hash_password(password: &str) -> String {
    let mut salt = [0u8; 16];
    rand::rng().fill_bytes(&mut salt);
    let salt = SaltString::encode_b64(&salt).expect("salt");
    argon().hash_password(password.as_bytes(), &salt).map(|h| h.to_string()).unwrap_or_default()
}

/// Whether `password` matches the stored PHC string (constant time inside argon2).
pub fn verify_password(password: &str, phc: &str) -> bool {
    PasswordHash::new(phc).is_ok_and(|h| argon().verify_password(password.as_bytes(), &h).is_ok())
}

/// A new random secret, hex.
pub fn random_hex(bytes: usize) -> String {
    let mut b = vec![0u8; bytes];
    rand::rng().fill_bytes(&mut b);
    hex::encode(b)
}

/// A new API token: `rgw_` + 8 hex characters of prefix (shown in lists, used to revoke) +
/// `_` + 64 hex characters of secret. Returns (token, prefix).
pub fn new_token() -> (String, String) {
    let prefix = random_hex(4);
    (format!("rgw_{prefix}_{}", random_hex(32)), prefix)
}

/// The prefix of a well-formed token.
pub fn token_prefix(token: &str) -> Option<&str> {
    let rest = token.strip_prefix("rgw_")?;
    let (prefix, secret) = rest.split_once('_')?;
    (prefix.len() == 8 && secret.len() == 64).then_some(prefix)
}

pub fn sha256(s: &str) -> Vec<u8> {
    Sha256::digest(s.as_bytes()).to_vec()
}

/// Constant-time equality of two hashes.
pub fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && bool::from(a.ct_eq(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_and_tokens() {
        let h = hash_password("correct horse");
        assert!(h.starts_with("$argon2id$v=19$m=19456,t=2,p=1$"), "{h}");
        assert!(verify_password("correct horse", &h));
        assert!(!verify_password("correct hors", &h));
        assert!(!verify_password("x", "not a phc string"));
        let (t, p) = new_token();
        assert_eq!(token_prefix(&t), Some(p.as_str()));
        assert_eq!(token_prefix("rgw_short_x"), None);
        assert!(same(&sha256(&t), &sha256(&t)) && !same(&sha256(&t), &sha256("other")));
    }
}
