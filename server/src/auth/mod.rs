//! Who is calling: accounts with a role, API tokens, browser sessions, and the audit log.
//!
//! [`principal`] is the caller as handlers see it (name, role, scopes); [`secret`] makes and
//! checks secrets (Argon2id passwords; tokens and session cookies as SHA-256 of 32 random
//! bytes, compared in constant time); [`accounts`] keeps them in SQLite; [`throttle`] counts
//! wrong passwords per account and per address. The HTTP side (the
//! middleware that turns a Bearer header or the session cookie into a principal, the access
//! rules) is in `http/authn.rs` and `http/access.rs`: this room knows nothing of HTTP.

pub mod accounts;
pub mod capability;
pub mod lifecycle;
pub mod principal;
pub mod secret;
pub mod throttle;

pub use accounts::{Accounts, AuthError};
pub use principal::{Principal, Role, Scope, Scopes};
