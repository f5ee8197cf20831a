//! LTI Advantage services, the tool calling the platform: a service token by the OAuth 2
//! client-credentials grant with a client assertion signed by the tool's key (IMS Security
//! Framework 4.1), kept until shortly before it expires; the course roster by Names and Role
//! Provisioning; a score posted to a line item by Assignment and Grade Services; and the
//! signed answer to a Deep Linking request.

use std::time::{Duration, Instant};

use serde::Deserialize;
use serde_json::{json, Value};

use super::{claim, Lti, LtiError, Platform};
use crate::auth::jwt::{bounded_body, now_s};
use crate::auth::secret::random_hex;
use crate::auth::Role;

/// A member of a course as the platform lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Member {
    pub subject: String,
    pub names: Vec<String>,
    pub email: Option<String>,
    pub role: Role,
    /// "Active" unless the platform says otherwise.
    pub active: bool,
}

/// A score for the gradebook.
#[derive(Debug, Clone)]
pub struct Score {
    pub user_subject: String,
    pub given: f64,
    pub maximum: f64,
    pub comment: String,
}

const MAX_ANSWER: usize = 4 * 1024 * 1024;

impl Lti {
    /// A token for `scope` at `p`'s token URL.
    async fn token(&self, p: &Platform, scope: &str) -> Result<String, LtiError> {
        let key = (p.id, scope.to_string());
        if let Some((t, until)) = self.tokens.lock().await.get(&key) {
            if Instant::now() < *until {
                return Ok(t.clone());
            }
        }
        let now = now_s();
        let assertion = self.key().await?.sign(&json!({
            "iss": p.client_id, "sub": p.client_id, "aud": p.auth_token_url,
            "iat": now, "exp": now + 300, "jti": random_hex(16),
        }))?;
        let form = [
            ("grant_type", "client_credentials"),
            ("client_assertion_type", "urn:ietf:params:oauth:client-assertion-type:jwt-bearer"),
            ("client_assertion", assertion.as_str()),
            ("scope", scope),
        ];
        let r = self
            .http
            .post(&p.auth_token_url)
            .header("content-type", "application/x-www-form-urlencoded")
            .header("accept", "application/json")
            .body(serde_urlencoded::to_string(form).unwrap_or_default())
            .send()
            .await
            .map_err(|e| LtiError::Platform(format!("token URL: {e}")))?;
        let status = r.status();
        let body = bounded_body(r, MAX_ANSWER).await.map_err(|e| LtiError::Platform(format!("token URL: {e}")))?;
        if !status.is_success() {
            return Err(LtiError::Platform(format!(
                "the token URL refused the tool (HTTP {}): {}",
                status.as_u16(),
                String::from_utf8_lossy(&body).chars().take(200).collect::<String>()
            )));
        }
        #[derive(Deserialize)]
        struct T {
            access_token: String,
            expires_in: Option<u64>,
        }
        let t: T = serde_json::from_slice(&body).map_err(|e| LtiError::Platform(format!("token URL: {e}")))?;
        let life = t.expires_in.unwrap_or(3600).clamp(60, 86_400) - 30;
        self.tokens.lock().await.insert(key, (t.access_token.clone(), Instant::now() + Duration::from_secs(life)));
        Ok(t.access_token)
    }

    /// The roster of a course (every page of the membership container).
    pub async fn roster(&self, p: &Platform, url: &str) -> Result<Vec<Member>, LtiError> {
        let token = self.token(p, super::scope::NRPS).await?;
        let mut out = Vec::new();
        let mut next = Some(url.to_string());
        let mut pages = 0;
        while let Some(u) = next.take() {
            pages += 1;
            if pages > 100 {
                return Err(LtiError::Platform("the roster has more than 100 pages".into()));
            }
            let r = self
                .http
                .get(&u)
                .bearer_auth(&token)
                .header("accept", "application/vnd.ims.lti-nrps.v2.membershipcontainer+json")
                .send()
                .await
                .map_err(|e| LtiError::Platform(format!("roster: {e}")))?;
            let status = r.status();
            // RFC 8288 Link: <...>; rel="next".
            next = r.headers().get_all("link").iter().filter_map(|v| v.to_str().ok()).find_map(|v| {
                v.split(',').find(|l| l.contains("rel=\"next\"")).and_then(|l| {
                    let (a, b) = (l.find('<')?, l.find('>')?);
                    Some(l[a + 1..b].to_string())
                })
            });
            let body = bounded_body(r, MAX_ANSWER).await.map_err(|e| LtiError::Platform(format!("roster: {e}")))?;
            if !status.is_success() {
                return Err(LtiError::Platform(format!("roster: HTTP {}", status.as_u16())));
            }
            let v: Value = serde_json::from_slice(&body).map_err(|e| LtiError::Platform(format!("roster: {e}")))?;
            for m in v["members"].as_array().into_iter().flatten() {
                let Some(sub) = m["user_id"].as_str().filter(|s| !s.is_empty() && s.len() <= 255) else { continue };
                let roles: Vec<String> = m["roles"]
                    .as_array()
                    .map(|a| a.iter().filter_map(|r| r.as_str().map(str::to_string)).collect())
                    .unwrap_or_default();
                let email = m["email"].as_str().map(str::to_string);
                let local = email.as_deref().and_then(|e| e.split_once('@')).map(|x| x.0.to_string());
                let names = [
                    m["preferred_username"].as_str().map(str::to_string),
                    local,
                    m["name"].as_str().map(str::to_string),
                ]
                .into_iter()
                .flatten()
                .collect();
                out.push(Member {
                    subject: sub.to_string(),
                    names,
                    email,
                    role: super::launch::role_of(&roles),
                    active: m["status"].as_str().is_none_or(|s| s == "Active"),
                });
            }
        }
        Ok(out)
    }

    /// Posts `s` to the line item `lineitem` (its `/scores`).
    pub async fn post_score(&self, p: &Platform, lineitem: &str, s: &Score) -> Result<(), LtiError> {
        let token = self.token(p, super::scope::SCORE).await?;
        // The scores URL is the line item's with `/scores` on its path (before any query).
        let url = match lineitem.split_once('?') {
            Some((path, q)) => format!("{}/scores?{q}", path.trim_end_matches('/')),
            None => format!("{}/scores", lineitem.trim_end_matches('/')),
        };
        let ts = jiff::Timestamp::now().to_string();
        let body = json!({
            "userId": s.user_subject, "scoreGiven": s.given, "scoreMaximum": s.maximum,
            "comment": s.comment, "activityProgress": "Completed", "gradingProgress": "FullyGraded",
            "timestamp": ts,
        });
        let r = self
            .http
            .post(&url)
            .bearer_auth(&token)
            .header("content-type", "application/vnd.ims.lis.v1.score+json")
            .body(body.to_string())
            .send()
            .await
            .map_err(|e| LtiError::Platform(format!("score: {e}")))?;
        if !r.status().is_success() {
            let status = r.status().as_u16();
            let why = bounded_body(r, 4096).await.unwrap_or_default();
            return Err(LtiError::Platform(format!(
                "the gradebook refused the score (HTTP {status}): {}",
                String::from_utf8_lossy(&why).chars().take(200).collect::<String>()
            )));
        }
        Ok(())
    }

    /// The signed Deep Linking answer placing `items` (content items) in the course.
    pub async fn deep_link_answer(
        &self,
        p: &Platform,
        deployment_id: &str,
        data: Option<&Value>,
        items: Vec<Value>,
    ) -> Result<String, LtiError> {
        let now = now_s();
        let mut c = json!({
            "iss": p.client_id, "aud": p.issuer, "iat": now, "exp": now + 600, "nonce": random_hex(16),
            claim::DEPLOYMENT_ID: deployment_id,
            claim::MESSAGE_TYPE: "LtiDeepLinkingResponse",
            claim::VERSION: "1.3.0",
            claim::DL_CONTENT_ITEMS: items,
        });
        if let Some(d) = data {
            c[claim::DL_DATA] = d.clone();
        }
        self.key().await?.sign(&c)
    }
}
