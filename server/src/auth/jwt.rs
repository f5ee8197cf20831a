//! JSON Web Tokens signed by another party: an LMS's LTI launches and the university's
//! OpenID provider's id_tokens. The signer's keys come from its JWKS URL and are kept; a
//! token naming a key not seen yet (the party rotated its keys) fetches them again, at most
//! once every [`REFETCH`] per URL, so a flood of made-up key ids costs one fetch. RS256,
//! RS384 and RS512 only: never `none`, never a symmetric algorithm (a public key used as an
//! HMAC secret), whatever the token's header says.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use jsonwebtoken::{Algorithm, DecodingKey, Validation};
use serde::Deserialize;
use serde_json::Value;

/// The shortest time between two fetches of one JWKS URL.
pub const REFETCH: Duration = Duration::from_secs(60);
/// Clock skew allowed on `exp`, `iat` and `nbf`, s.
pub const LEEWAY_S: u64 = 60;
/// A JWKS document larger than this is refused.
const MAX_JWKS_BYTES: usize = 256 * 1024;

#[derive(Debug, thiserror::Error)]
pub enum JwtError {
    /// The signer's keys could not be had (its JWKS URL is down or answers nonsense).
    #[error("the keys at {url} could not be read: {why}")]
    Keys { url: String, why: String },
    /// The token does not check out; the text says which check.
    #[error("{0}")]
    Invalid(String),
}

#[derive(Debug, Clone, Deserialize)]
struct Jwk {
    kid: Option<String>,
    kty: String,
    n: Option<String>,
    e: Option<String>,
    #[serde(rename = "use")]
    use_: Option<String>,
}

#[derive(Debug, Deserialize)]
struct JwkSet {
    keys: Vec<Jwk>,
}

#[derive(Debug)]
struct Fetched {
    keys: Vec<Jwk>,
    at: Instant,
    /// Why the last fetch failed (the keys are the last good ones).
    failed: Option<String>,
}

/// What a token must say: who signed it, for whom.
#[derive(Debug, Clone)]
pub struct Expect<'a> {
    pub issuer: &'a str,
    pub audience: &'a str,
}

/// The keys of the parties the gateway trusts, by JWKS URL.
#[derive(Debug)]
pub struct RemoteKeys {
    http: reqwest::Client,
    cache: tokio::sync::Mutex<HashMap<String, Fetched>>,
}

/// A client for calls to other parties: bounded in time, no redirects (a key set or token
/// endpoint that redirects is misconfigured, and a redirect could point anywhere).
pub fn outbound_client() -> reqwest::Client {
    reqwest::Client::builder()
        .connect_timeout(Duration::from_secs(5))
        .timeout(Duration::from_secs(15))
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap_or_default()
}

/// Reads a response body of at most `max` bytes.
pub async fn bounded_body(mut r: reqwest::Response, max: usize) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    while let Some(chunk) = r.chunk().await.map_err(|e| e.to_string())? {
        if out.len() + chunk.len() > max {
            return Err(format!("the answer is larger than {max} bytes"));
        }
        out.extend_from_slice(&chunk);
    }
    Ok(out)
}

impl Default for RemoteKeys {
    fn default() -> Self {
        Self { http: outbound_client(), cache: tokio::sync::Mutex::new(HashMap::new()) }
    }
}

impl RemoteKeys {
    async fn fetch(&self, url: &str) -> Result<Vec<Jwk>, JwtError> {
        let bad = |why: String| JwtError::Keys { url: url.to_string(), why };
        let r = self.http.get(url).header("accept", "application/json").send().await.map_err(|e| bad(e.to_string()))?;
        if !r.status().is_success() {
            return Err(bad(format!("HTTP {}", r.status().as_u16())));
        }
        let body = bounded_body(r, MAX_JWKS_BYTES).await.map_err(bad)?;
        let set: JwkSet = serde_json::from_slice(&body).map_err(|e| bad(format!("not a JWK set: {e}")))?;
        Ok(set.keys)
    }

    /// The key `kid` of the set at `url` (the only RSA key when the token names none).
    async fn key(&self, url: &str, kid: Option<&str>) -> Result<Jwk, JwtError> {
        let pick = |keys: &[Jwk]| -> Option<Jwk> {
            let rsa = keys.iter().filter(|k| k.kty == "RSA" && k.use_.as_deref().is_none_or(|u| u == "sig"));
            match kid {
                Some(kid) => rsa.clone().find(|k| k.kid.as_deref() == Some(kid)).cloned(),
                None => {
                    let v: Vec<&Jwk> = rsa.collect();
                    (v.len() == 1).then(|| v[0].clone())
                }
            }
        };
        let unknown =
            || JwtError::Invalid(format!("the token is signed with a key the signer does not publish ({kid:?})"));
        // The lock is held to look and to store, never across a fetch: one party's slow key
        // set holds up nobody else's launch or sign-in.
        {
            let cache = self.cache.lock().await;
            if let Some(f) = cache.get(url) {
                if let Some(k) = pick(&f.keys) {
                    return Ok(k);
                }
                if f.at.elapsed() < REFETCH {
                    return Err(match &f.failed {
                        Some(why) => JwtError::Keys {
                            url: url.to_string(),
                            why: format!("{why} (tried less than a minute ago)"),
                        },
                        None => unknown(),
                    });
                }
            }
        }
        let fetched = self.fetch(url).await;
        let mut cache = self.cache.lock().await;
        match fetched {
            Ok(keys) => {
                let found = pick(&keys);
                cache.insert(url.to_string(), Fetched { keys, at: Instant::now(), failed: None });
                found.ok_or_else(unknown)
            }
            Err(e) => {
                // A failure is remembered too (the last good keys kept), so a flood of tokens
                // naming a signer that is down costs one fetch a minute, not one each.
                let why = match &e {
                    JwtError::Keys { why, .. } => why.clone(),
                    JwtError::Invalid(m) => m.clone(),
                };
                let keys = cache.remove(url).map(|f| f.keys).unwrap_or_default();
                cache.insert(url.to_string(), Fetched { keys, at: Instant::now(), failed: Some(why) });
                Err(e)
            }
        }
    }

    /// Checks `token`'s signature against the keys at `jwks_url`, and its issuer, audience
    /// and times; returns its claims.
    pub async fn verify(&self, jwks_url: &str, token: &str, expect: &Expect<'_>) -> Result<Value, JwtError> {
        let header = jsonwebtoken::decode_header(token).map_err(|e| JwtError::Invalid(format!("not a JWT: {e}")))?;
        if !matches!(header.alg, Algorithm::RS256 | Algorithm::RS384 | Algorithm::RS512) {
            return Err(JwtError::Invalid(format!("the token's algorithm {:?} is not accepted (RS256)", header.alg)));
        }
        let jwk = self.key(jwks_url, header.kid.as_deref()).await?;
        let (Some(n), Some(e)) = (jwk.n.as_deref(), jwk.e.as_deref()) else {
            return Err(JwtError::Invalid("the signer's key has no modulus or exponent".into()));
        };
        let key =
            DecodingKey::from_rsa_components(n, e).map_err(|e| JwtError::Invalid(format!("the signer's key: {e}")))?;
        let mut v = Validation::new(header.alg);
        v.leeway = LEEWAY_S;
        v.set_issuer(&[expect.issuer]);
        v.set_audience(&[expect.audience]);
        v.validate_nbf = true;
        v.set_required_spec_claims(&["exp", "iss", "aud"]);
        let data = jsonwebtoken::decode::<Value>(token, &key, &v).map_err(|e| JwtError::Invalid(describe(&e)))?;
        let claims = data.claims;
        // Several audiences: the party must say which one it meant; an azp, when there is
        // one, must be us (OpenID Connect Core 3.1.3.7).
        let several = claims["aud"].as_array().is_some_and(|a| a.len() > 1);
        match claims.get("azp").map(|v| v.as_str()) {
            Some(Some(azp)) if azp == expect.audience => {}
            None if !several => {}
            _ => return Err(JwtError::Invalid("the token's authorized party (azp) is not this gateway".into())),
        }
        // Issued in the future: a clock far off, or a token made to outlive its window.
        if claims["iat"].as_u64().is_some_and(|iat| iat > now_s() + LEEWAY_S) {
            return Err(JwtError::Invalid("the token is issued in the future (iat)".into()));
        }
        Ok(claims)
    }
}

fn describe(e: &jsonwebtoken::errors::Error) -> String {
    use jsonwebtoken::errors::ErrorKind as K;
    match e.kind() {
        K::InvalidSignature => "the token's signature does not match the signer's key".into(),
        K::ExpiredSignature => "the token has expired".into(),
        K::ImmatureSignature => "the token is not valid yet".into(),
        K::InvalidAudience => "the token is for another audience (client id)".into(),
        K::InvalidIssuer => "the token is from another issuer".into(),
        K::MissingRequiredClaim(c) => format!("the token has no {c} claim"),
        _ => format!("the token does not check out: {e}"),
    }
}

/// base64url without padding (JWK numbers, PKCE).
pub fn b64url(bytes: &[u8]) -> String {
    use base64::Engine as _;
    base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(bytes)
}

/// Seconds since the Unix epoch.
pub fn now_s() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}
