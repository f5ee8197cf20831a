//! Secrets: Argon2id password hashes (OWASP parameters: 19 MiB, 2 passes, 1 lane), and
//! tokens, session cookies and one-time codes as 32 random bytes stored only as SHA-256
//! (they are high-entropy, so a fast hash is enough and lookups stay cheap), compared in
//! constant time.

use std::cell::RefCell;

use argon2::password_hash::{Output, PasswordHash, SaltString};
use argon2::{Algorithm, Argon2, Block, Params, Version};
use rand::RngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

fn params() -> Params {
    Params::new(19 * 1024, 2, 1, Some(32)).expect("argon2 parameters")
}

thread_local! {
    /// The hash's 19 MiB working memory, kept by the thread that hashes: allocating it for
    /// each hash left each one's pages with the allocator (measured: +18 MB of RSS per
    /// login, issue 25), so the few threads that hash (`auth::accounts`) reuse their own.
    static BLOCKS: RefCell<Vec<Block>> = const { RefCell::new(Vec::new()) };
}

/// Argon2id of `password` with `salt` and `p` into `out`, in this thread's working memory.
fn argon2id(p: &Params, password: &[u8], salt: &[u8], out: &mut [u8]) -> bool {
    BLOCKS.with(|b| {
        let mut b = b.borrow_mut();
        if b.len() != p.block_count() {
            *b = vec![Block::default(); p.block_count()];
        }
        Argon2::new(Algorithm::Argon2id, Version::V0x13, p.clone())
            .hash_password_into_with_memory(password, salt, out, &mut b[..])
            .is_ok()
    })
}

/// The PHC string of `password` (slow on purpose: call it off the async runtime).
pub fn hash_password(password: &str) -> String {
    let mut salt = [0u8; 16];
    rand::rng().fill_bytes(&mut salt);
    let p = params();
    let mut out = [0u8; 32];
    if !argon2id(&p, password.as_bytes(), &salt, &mut out) {
        return String::new();
    }
    let (Ok(salt), Ok(out)) = (SaltString::encode_b64(&salt), Output::new(&out)) else { return String::new() };
    format!("$argon2id$v=19$m={},t={},p={}${}${}", p.m_cost(), p.t_cost(), p.p_cost(), salt.as_str(), out)
}

/// Whether `password` matches the stored PHC string (compared in constant time).
pub fn verify_password(password: &str, phc: &str) -> bool {
    let Ok(h) = PasswordHash::new(phc) else { return false };
    let (Some(want), Some(salt)) = (h.hash, h.salt) else { return false };
    if h.algorithm.as_str() != "argon2id" || h.version.is_some_and(|v| v != 0x13) {
        return false;
    }
    let Ok(p) = Params::try_from(&h) else { return false };
    let mut sb = [0u8; 64];
    let Ok(salt) = salt.decode_b64(&mut sb) else { return false };
    let mut out = vec![0u8; want.len()];
    argon2id(&p, password.as_bytes(), salt, &mut out) && same(&out, want.as_bytes())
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
        // A hash made by the argon2 crate's own PHC path verifies here, and ours there.
        use argon2::password_hash::{PasswordHasher, PasswordVerifier};
        let salt = SaltString::encode_b64(b"0123456789abcdef").unwrap();
        let a = Argon2::new(Algorithm::Argon2id, Version::V0x13, params());
        let theirs = a.hash_password(b"correct horse", &salt).unwrap().to_string();
        assert!(verify_password("correct horse", &theirs) && !verify_password("correct hors", &theirs));
        assert!(a.verify_password(b"correct horse", &PasswordHash::new(&h).unwrap()).is_ok());
        let (t, p) = new_token();
        assert_eq!(token_prefix(&t), Some(p.as_str()));
        assert_eq!(token_prefix("rgw_short_x"), None);
        assert!(same(&sha256(&t), &sha256(&t)) && !same(&sha256(&t), &sha256("other")));
    }
}
