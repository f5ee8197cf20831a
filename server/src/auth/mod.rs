//! Who is calling: accounts with a role, API tokens, browser sessions, and the audit log.
//!
//! [`principal`] is the caller as handlers see it (name, role, scopes); [`secret`] makes and
//! checks secrets (Argon2id passwords; tokens and session cookies as SHA-256 of 32 random
//! bytes, compared in constant time); [`accounts`] keeps them in SQLite; [`throttle`] counts
//! wrong passwords per account and per address; [`identity`] signs in users whom an LMS or
//! the university's OpenID provider vouches for, [`jwt`] checks those parties' tokens and
//! [`sso`] is the OpenID Connect login itself. The HTTP side (the
//! middleware that turns a Bearer header or the session cookie into a principal, the access
//! rules) is in `http/authn.rs` and `http/access.rs`: this room knows nothing of HTTP.

pub mod accounts;
pub mod capability;
pub mod identity;
pub mod jwt;
pub mod lifecycle;
pub mod principal;
pub mod secret;
pub mod sso;
pub mod throttle;

pub use accounts::{Accounts, AuthError};
pub use principal::{Principal, Role, Scope, Scopes};
