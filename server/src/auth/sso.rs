//! Single sign-on with the university's OpenID provider (TOML `[sso]`): the authorization
//! code flow with PKCE (S256), the provider found by discovery
//! (`{issuer}/.well-known/openid-configuration`), its id_token checked against its published
//! keys ([`super::jwt`]), the nonce and the state each used once, and the browser that began
//! a login the only one that may finish it (the state is bound to a cookie). A claim names the
//! role. This module knows nothing of HTTP routes: `http/sso.rs` calls [`Sso::begin`] and
//! [`Sso::finish`].

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Deserialize;
use sha2::Digest;

use super::identity::{External, RoleRule};
use super::jwt::{b64url, bounded_body, outbound_client, Expect, JwtError, RemoteKeys};
use super::secret::{random_hex, same, sha256};
use super::Role;

/// A login must be finished within this time of its start.
pub const PENDING_FOR: Duration = Duration::from_secs(600);
/// Logins begun and not finished kept at most (the oldest are dropped first).
pub const MAX_PENDING: usize = 10_000;
/// Discovery is read again after this long.
const DISCOVERY_FOR: Duration = Duration::from_secs(3600);

#[derive(Debug, thiserror::Error)]
pub enum SsoError {
    /// The provider could not be reached or answered nonsense (502).
    #[error("the sign-in provider: {0}")]
    Provider(String),
    /// The login does not check out (401); the text says which check.
    #[error("{0}")]
    Refused(String),
}

impl From<JwtError> for SsoError {
    fn from(e: JwtError) -> Self {
        match e {
            JwtError::Keys { .. } => Self::Provider(e.to_string()),
            JwtError::Invalid(m) => Self::Refused(format!("id_token: {m}")),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
struct Discovery {
    issuer: String,
    authorization_endpoint: String,
    token_endpoint: String,
    jwks_uri: String,
}

#[derive(Debug)]
struct Pending {
    nonce: String,
    verifier: String,
    binding: Vec<u8>,
    redirect_uri: String,
    at: Instant,
}

/// The provider the gateway signs users in with.
#[derive(Clone, PartialEq, Eq)]
pub struct SsoConfig {
    /// The provider's issuer URL (discovery at `{issuer}/.well-known/openid-configuration`).
    pub issuer: String,
    pub client_id: String,
    /// The client secret (from `client_secret_file`); None: a public client (PKCE alone).
    pub client_secret: Option<String>,
    /// The login button's words ("Sign in with {name}").
    pub name: String,
    pub scopes: Vec<String>,
    /// The claim that holds the user's groups or roles (a string or an array of strings).
    pub role_claim: Option<String>,
    /// Values of `role_claim` that make an instructor, or an admin; anyone else is a student.
    pub instructor_values: Vec<String>,
    pub admin_values: Vec<String>,
}

impl std::fmt::Debug for SsoConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SsoConfig")
            .field("issuer", &self.issuer)
            .field("client_id", &self.client_id)
            .field("client_secret", &self.client_secret.as_ref().map(|_| "(set)"))
            .field("name", &self.name)
            .field("role_claim", &self.role_claim)
            .finish()
    }
}

impl SsoConfig {
    /// A configuration for tests and examples.
    pub fn example() -> Self {
        Self {
            issuer: "https://login.uni.example".into(),
            client_id: "rig-gateway".into(),
            client_secret: None,
            name: "University login".into(),
            scopes: vec!["openid".into(), "profile".into(), "email".into()],
            role_claim: None,
            instructor_values: Vec::new(),
            admin_values: Vec::new(),
        }
    }
}

/// The OpenID Connect login.
#[derive(Debug)]
pub struct Sso {
    pub config: SsoConfig,
    secret: Option<String>,
    http: reqwest::Client,
    keys: Arc<RemoteKeys>,
    discovery: tokio::sync::Mutex<Option<(Discovery, Instant)>>,
    pending: std::sync::Mutex<HashMap<String, Pending>>,
}

fn trim(u: &str) -> &str {
    u.trim_end_matches('/')
}

/// Makes room in a map of logins in flight: those older than `life` go, and the oldest when
/// `max` are left (the LTI logins and deep links keep theirs the same way).
pub fn make_room<T>(m: &mut HashMap<String, T>, at: impl Fn(&T) -> Instant, life: Duration, max: usize) {
    m.retain(|_, v| at(v).elapsed() < life);
    if m.len() >= max {
        if let Some(k) = m.iter().min_by_key(|(_, v)| at(v)).map(|(k, _)| k.clone()) {
            m.remove(&k);
        }
    }
}

/// The role `claims` give, by the configured claim and values.
pub fn role_of(cfg: &SsoConfig, claims: &serde_json::Value) -> Role {
    let Some(name) = &cfg.role_claim else { return Role::Student };
    let values: Vec<String> = match &claims[name.as_str()] {
        serde_json::Value::String(s) => vec![s.clone()],
        serde_json::Value::Array(a) => a.iter().filter_map(|v| v.as_str().map(str::to_string)).collect(),
        _ => Vec::new(),
    };
    let has = |set: &[String]| values.iter().any(|v| set.contains(v));
    if has(&cfg.admin_values) {
        Role::Admin
    } else if has(&cfg.instructor_values) {
        Role::Instructor
    } else {
        Role::Student
    }
}

/// The names a new account may take from `claims`, best first.
pub fn names_of(claims: &serde_json::Value) -> Vec<String> {
    let s = |k: &str| claims[k].as_str().map(str::to_string);
    let local = s("email").and_then(|e| e.split_once('@').map(|x| x.0.to_string()));
    [s("preferred_username"), local, s("name")].into_iter().flatten().collect()
}

impl Sso {
    pub fn new(config: SsoConfig, secret: Option<String>, keys: Arc<RemoteKeys>) -> Self {
        Self {
            config,
            secret,
            http: outbound_client(),
            keys,
            discovery: tokio::sync::Mutex::new(None),
            pending: std::sync::Mutex::new(HashMap::new()),
        }
    }

    async fn discover(&self) -> Result<Discovery, SsoError> {
        let mut d = self.discovery.lock().await;
        if let Some((doc, at)) = d.as_ref() {
            if at.elapsed() < DISCOVERY_FOR {
                return Ok(doc.clone());
            }
        }
        let url = format!("{}/.well-known/openid-configuration", trim(&self.config.issuer));
        let r = self.http.get(&url).send().await.map_err(|e| SsoError::Provider(format!("{url}: {e}")))?;
        if !r.status().is_success() {
            return Err(SsoError::Provider(format!("{url}: HTTP {}", r.status().as_u16())));
        }
        let body = bounded_body(r, 256 * 1024).await.map_err(|e| SsoError::Provider(format!("{url}: {e}")))?;
        let doc: Discovery = serde_json::from_slice(&body)
            .map_err(|e| SsoError::Provider(format!("{url}: not a discovery document: {e}")))?;
        if trim(&doc.issuer) != trim(&self.config.issuer) {
            return Err(SsoError::Provider(format!(
                "the discovery document names issuer {:?}, the config {:?}",
                doc.issuer, self.config.issuer
            )));
        }
        *d = Some((doc.clone(), Instant::now()));
        Ok(doc)
    }

    /// Begins a login: the provider's address to send the browser to, and the value of the
    /// cookie that binds this login to that browser.
    pub async fn begin(&self, redirect_uri: &str) -> Result<(String, String), SsoError> {
        let d = self.discover().await?;
        let (state, nonce, verifier, binding) = (random_hex(24), random_hex(24), random_hex(32), random_hex(24));
        let challenge = b64url(&sha2::Sha256::digest(verifier.as_bytes()));
        {
            let mut p = self.pending.lock().expect("sso lock");
            make_room(&mut p, |v| v.at, PENDING_FOR, MAX_PENDING);
            p.insert(
                state.clone(),
                Pending {
                    nonce: nonce.clone(),
                    verifier,
                    binding: sha256(&binding),
                    redirect_uri: redirect_uri.to_string(),
                    at: Instant::now(),
                },
            );
        }
        let scope = self.config.scopes.join(" ");
        let q: String = form_urlencoded::Serializer::new(String::new())
            .append_pair("response_type", "code")
            .append_pair("client_id", &self.config.client_id)
            .append_pair("redirect_uri", redirect_uri)
            .append_pair("scope", &scope)
            .append_pair("state", &state)
            .append_pair("nonce", &nonce)
            .append_pair("code_challenge", &challenge)
            .append_pair("code_challenge_method", "S256")
            .finish();
        let sep = if d.authorization_endpoint.contains('?') { '&' } else { '?' };
        Ok((format!("{}{sep}{q}", d.authorization_endpoint), binding))
    }

    /// Finishes a login the provider sent back: the state known, unused, young and bound to
    /// this browser; the code exchanged (with the PKCE verifier); the id_token checked.
    pub async fn finish(&self, code: &str, state: &str, binding: Option<&str>) -> Result<External, SsoError> {
        let p = self.pending.lock().expect("sso lock").remove(state);
        let Some(p) = p.filter(|p| p.at.elapsed() < PENDING_FOR) else {
            return Err(SsoError::Refused(
                "state: this login is unknown, used already or older than 10 minutes; sign in again".into(),
            ));
        };
        if !binding.is_some_and(|b| same(&sha256(b), &p.binding)) {
            return Err(SsoError::Refused("state: this login was begun in another browser; sign in again".into()));
        }
        let d = self.discover().await?;
        let form = vec![
            ("grant_type", "authorization_code".to_string()),
            ("code", code.to_string()),
            ("redirect_uri", p.redirect_uri.clone()),
            ("code_verifier", p.verifier.clone()),
            ("client_id", self.config.client_id.clone()),
        ];
        let mut req = self.http.post(&d.token_endpoint);
        // A confidential client authenticates with HTTP Basic; a public one is its PKCE.
        if let Some(s) = &self.secret {
            req = req.basic_auth(&self.config.client_id, Some(s));
        }
        let body = serde_urlencoded::to_string(&form).unwrap_or_default();
        let r = req
            .header("content-type", "application/x-www-form-urlencoded")
            .header("accept", "application/json")
            .body(body)
            .send()
            .await
            .map_err(|e| SsoError::Provider(format!("token endpoint: {e}")))?;
        let status = r.status();
        let body = bounded_body(r, 256 * 1024).await.map_err(|e| SsoError::Provider(format!("token endpoint: {e}")))?;
        if !status.is_success() {
            let why = String::from_utf8_lossy(&body).chars().take(200).collect::<String>();
            return Err(SsoError::Refused(format!("the provider refused the code (HTTP {}): {why}", status.as_u16())));
        }
        #[derive(Deserialize)]
        struct Tokens {
            id_token: String,
        }
        let t: Tokens = serde_json::from_slice(&body)
            .map_err(|e| SsoError::Provider(format!("token endpoint: no id_token in its answer: {e}")))?;
        let claims = self
            .keys
            .verify(&d.jwks_uri, &t.id_token, &Expect { issuer: &d.issuer, audience: &self.config.client_id })
            .await?;
        if claims["nonce"].as_str() != Some(p.nonce.as_str()) {
            return Err(SsoError::Refused("id_token: its nonce is not this login's".into()));
        }
        let Some(sub) = claims["sub"].as_str().filter(|s| !s.is_empty() && s.len() <= 255) else {
            return Err(SsoError::Refused("id_token: no subject (sub)".into()));
        };
        Ok(External {
            issuer: trim(&d.issuer).to_string(),
            subject: sub.to_string(),
            names: names_of(&claims),
            email: claims["email"].as_str().filter(|e| e.len() <= 254).map(str::to_string),
            role: role_of(&self.config, &claims),
            rule: RoleRule::Follow,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_role_comes_from_the_configured_claim_and_values() {
        let cfg = SsoConfig {
            role_claim: Some("groups".into()),
            instructor_values: vec!["staff".into()],
            admin_values: vec!["lab-admins".into()],
            ..SsoConfig::example()
        };
        let r = |v: serde_json::Value| role_of(&cfg, &v);
        assert_eq!(r(serde_json::json!({"groups": ["students"]})), Role::Student);
        assert_eq!(r(serde_json::json!({"groups": ["students", "staff"]})), Role::Instructor);
        assert_eq!(r(serde_json::json!({"groups": "lab-admins"})), Role::Admin);
        assert_eq!(r(serde_json::json!({"groups": 7})), Role::Student);
        assert_eq!(r(serde_json::json!({})), Role::Student);
        let names = names_of(&serde_json::json!({"email": "ada@uni.edu", "name": "Ada L"}));
        assert_eq!(names, ["ada", "Ada L"]);
    }
}
