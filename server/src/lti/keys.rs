//! The tool's own key pair: RSA 2048, made at the first LTI use and kept in SQLite
//! (`tool_keys`); it signs the tool's messages to a platform (deep-linking answers, the client
//! assertion of a service token) and its public half is at `GET /api/v1/lti/jwks`.

use jsonwebtoken::{Algorithm, EncodingKey, Header};
use rsa::pkcs1::{DecodeRsaPrivateKey, EncodeRsaPrivateKey};
use rsa::traits::PublicKeyParts;
use serde_json::{json, Value};
use sha2::Digest;

use super::LtiError;
use crate::auth::jwt::b64url;
use crate::store::Store;

/// The tool's signing key.
pub struct ToolKey {
    pub kid: String,
    encoding: EncodingKey,
    n: String,
    e: String,
}

impl std::fmt::Debug for ToolKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ToolKey").field("kid", &self.kid).finish_non_exhaustive()
    }
}

fn from_der(kid: String, der: &[u8]) -> Result<ToolKey, LtiError> {
    let key = rsa::RsaPrivateKey::from_pkcs1_der(der).map_err(|e| LtiError::Internal(format!("tool key: {e}")))?;
    let public = key.to_public_key();
    Ok(ToolKey {
        kid,
        encoding: EncodingKey::from_rsa_der(der),
        n: b64url(&public.n().to_bytes_be()),
        e: b64url(&public.e().to_bytes_be()),
    })
}

impl ToolKey {
    /// The newest key of the store, made (and stored) if there is none.
    pub async fn load_or_make(store: &Store) -> Result<Self, LtiError> {
        let row: Option<(String, Vec<u8>)> =
            sqlx::query_as("SELECT kid, der FROM tool_keys ORDER BY created_at DESC, rowid DESC LIMIT 1")
                .fetch_optional(store.reader())
                .await
                .map_err(|e| LtiError::Internal(e.to_string()))?;
        if let Some((kid, der)) = row {
            return from_der(kid, &der);
        }
        let der = tokio::task::spawn_blocking(|| -> Result<Vec<u8>, String> {
            let key = rsa::RsaPrivateKey::new(&mut rand_core::OsRng, 2048).map_err(|e| e.to_string())?;
            Ok(key.to_pkcs1_der().map_err(|e| e.to_string())?.as_bytes().to_vec())
        })
        .await
        .map_err(|e| LtiError::Internal(e.to_string()))?
        .map_err(LtiError::Internal)?;
        let kid = hex::encode(&sha2::Sha256::digest(&der)[..8]);
        let (k, d) = (kid.clone(), der.clone());
        store
            .write_ok(move |c| {
                let (k, d) = (k.clone(), d.clone());
                Box::pin(async move {
                    sqlx::query("INSERT OR IGNORE INTO tool_keys (kid, der, created_at) VALUES (?, ?, ?)")
                        .bind(k)
                        .bind(d)
                        .bind(crate::time::now_rfc3339())
                        .execute(&mut *c)
                        .await?;
                    Ok(())
                })
            })
            .await
            .map_err(|e| LtiError::Internal(e.to_string()))?;
        from_der(kid, &der)
    }

    /// The public key as a JWK set.
    pub fn jwks(&self) -> Value {
        json!({"keys": [{"kty": "RSA", "alg": "RS256", "use": "sig", "kid": self.kid, "n": self.n, "e": self.e}]})
    }

    /// `claims` signed (RS256, this key's kid in the header).
    pub fn sign(&self, claims: &Value) -> Result<String, LtiError> {
        let mut h = Header::new(Algorithm::RS256);
        h.kid = Some(self.kid.clone());
        jsonwebtoken::encode(&h, claims, &self.encoding).map_err(|e| LtiError::Internal(format!("signing: {e}")))
    }
}
