//! `[sso]`: sign-in with the university's OpenID provider (`auth/sso.rs`), and whether the
//! local password login stays on beside it.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use crate::auth::sso::SsoConfig;

/// `[sso]` as the file says it; every key optional. Without `issuer` there is no SSO.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileSso {
    pub(super) issuer: Option<String>,
    pub(super) client_id: Option<String>,
    pub(super) client_secret_file: Option<PathBuf>,
    pub(super) client_secret: Option<String>,
    pub(super) name: Option<String>,
    pub(super) scopes: Option<Vec<String>>,
    pub(super) role_claim: Option<String>,
    pub(super) instructor_values: Option<Vec<String>>,
    pub(super) admin_values: Option<Vec<String>>,
    pub(super) password_login: Option<bool>,
}

/// `[sso]` checked: the provider (None: no SSO) and whether password login stays on.
pub(super) fn resolve(f: Option<FileSso>) -> Result<(Option<SsoConfig>, bool), String> {
    let Some(f) = f else { return Ok((None, true)) };
    let password_login = f.password_login.unwrap_or(true);
    let Some(issuer) = f.issuer else {
        if !password_login {
            return Err("sso.password_login = false needs sso.issuer: nobody could sign in".into());
        }
        return Ok((None, true));
    };
    let issuer = issuer.trim_end_matches('/').to_string();
    let local = issuer.starts_with("http://127.")
        || issuer.starts_with("http://localhost")
        || issuer.starts_with("http://[::1]");
    if !issuer.starts_with("https://") && !local {
        return Err(format!("sso.issuer: must be an https:// URL (http:// only on loopback), got {issuer:?}"));
    }
    let client_id = f.client_id.filter(|c| !c.trim().is_empty()).ok_or("sso.client_id: needed with sso.issuer")?;
    let client_secret = match (f.client_secret_file, f.client_secret) {
        (Some(_), Some(_)) => return Err("sso: give client_secret_file or client_secret, not both".into()),
        (Some(p), None) => Some(
            std::fs::read_to_string(&p)
                .map_err(|e| format!("sso.client_secret_file: cannot read {}: {e}", p.display()))?
                .trim()
                .to_string(),
        ),
        (None, s) => s,
    };
    let scopes = f.scopes.unwrap_or_else(|| vec!["openid".into(), "profile".into(), "email".into()]);
    if !scopes.iter().any(|s| s == "openid") {
        return Err(format!("sso.scopes: must include \"openid\", got {scopes:?}"));
    }
    let name = f.name.unwrap_or_else(|| "single sign-on".into());
    if name.chars().count() > 64 {
        return Err("sso.name: at most 64 characters".into());
    }
    Ok((
        Some(SsoConfig {
            issuer,
            client_id,
            client_secret,
            name,
            scopes,
            role_claim: f.role_claim,
            instructor_values: f.instructor_values.unwrap_or_default(),
            admin_values: f.admin_values.unwrap_or_default(),
        }),
        password_login,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sso_needs_an_issuer_and_a_client_and_never_locks_everyone_out() {
        assert_eq!(resolve(None).unwrap(), (None, true));
        let f =
            |issuer: &str| FileSso { issuer: Some(issuer.into()), client_id: Some("gw".into()), ..FileSso::default() };
        let (c, pw) = resolve(Some(f("https://login.uni.example/"))).unwrap();
        assert_eq!((c.unwrap().issuer, pw), ("https://login.uni.example".to_string(), true));
        assert!(resolve(Some(f("http://login.uni.example"))).unwrap_err().contains("https://"));
        assert!(resolve(Some(f("http://127.0.0.1:9400"))).is_ok());
        let e = resolve(Some(FileSso { password_login: Some(false), ..FileSso::default() })).unwrap_err();
        assert!(e.contains("nobody could sign in"), "{e}");
        let e = resolve(Some(FileSso { client_id: None, ..f("https://x") })).unwrap_err();
        assert!(e.starts_with("sso.client_id"), "{e}");
    }
}
