//! The LMSs an admin registered: what the platform told its admin (issuer, client id,
//! deployment ids, its login, token and key-set URLs), kept in `lti_platforms`.

use serde::{Deserialize, Serialize};
use sqlx::Row;
use utoipa::ToSchema;

use super::{Lti, LtiError};

/// A registered platform.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Platform {
    pub id: i64,
    /// A name for people ("Moodle of the university").
    pub name: String,
    /// The platform's issuer (`iss` of its id_tokens), e.g. `https://moodle.uni.example`.
    pub issuer: String,
    /// The client id the platform gave the tool.
    pub client_id: String,
    /// The deployment ids launches may come from.
    pub deployments: Vec<String>,
    /// The platform's OIDC authorization URL (Moodle: `/mod/lti/auth.php`).
    pub auth_login_url: String,
    /// The platform's OAuth 2 token URL (Moodle: `/mod/lti/token.php`).
    pub auth_token_url: String,
    /// The platform's public key set URL (Moodle: `/mod/lti/certs.php`).
    pub jwks_url: String,
    pub created_at: String,
}

/// `POST /api/v1/lti/platforms`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewPlatform {
    #[schema(min_length = 1, max_length = 100)]
    pub name: String,
    pub issuer: String,
    #[schema(min_length = 1, max_length = 255)]
    pub client_id: String,
    /// At least one.
    pub deployments: Vec<String>,
    pub auth_login_url: String,
    pub auth_token_url: String,
    pub jwks_url: String,
}

fn url(field: &'static str, u: &str) -> Result<(), LtiError> {
    let local = ["http://127.", "http://localhost", "http://[::1]"].iter().any(|p| u.starts_with(p));
    if !(u.starts_with("https://") || local) || u.len() > 2000 || u.contains(char::is_whitespace) {
        return Err(LtiError::Invalid {
            field,
            reason: format!("must be an https:// URL (http:// only on loopback), at most 2000 characters, got {u:?}"),
        });
    }
    Ok(())
}

impl NewPlatform {
    fn check(&self) -> Result<(), LtiError> {
        let n = self.name.chars().count();
        if !(1..=100).contains(&n) || self.name.chars().any(char::is_control) {
            return Err(LtiError::Invalid {
                field: "name",
                reason: format!("must be 1-100 printable characters, got {n}"),
            });
        }
        url("issuer", &self.issuer)?;
        if self.client_id.is_empty() || self.client_id.len() > 255 {
            return Err(LtiError::Invalid { field: "client_id", reason: "must be 1-255 characters".into() });
        }
        if self.deployments.is_empty()
            || self.deployments.len() > 100
            || self.deployments.iter().any(|d| d.is_empty() || d.len() > 255)
        {
            return Err(LtiError::Invalid {
                field: "deployments",
                reason: "must name 1-100 deployment ids of 1-255 characters".into(),
            });
        }
        url("auth_login_url", &self.auth_login_url)?;
        url("auth_token_url", &self.auth_token_url)?;
        url("jwks_url", &self.jwks_url)
    }
}

fn row(r: &sqlx::sqlite::SqliteRow) -> Platform {
    Platform {
        id: r.get("id"),
        name: r.get("name"),
        issuer: r.get("issuer"),
        client_id: r.get("client_id"),
        deployments: serde_json::from_str(r.get::<&str, _>("deployments")).unwrap_or_default(),
        auth_login_url: r.get("auth_login_url"),
        auth_token_url: r.get("auth_token_url"),
        jwks_url: r.get("jwks_url"),
        created_at: r.get("created_at"),
    }
}

const COLUMNS: &str = "id, name, issuer, client_id, deployments, auth_login_url, auth_token_url, jwks_url, created_at";

impl Lti {
    pub async fn add_platform(&self, p: NewPlatform) -> Result<Platform, LtiError> {
        p.check()?;
        let r = self
            .store
            .write(move |c| {
                let p = p.clone();
                Box::pin(async move {
                    let r = sqlx::query(&format!(
                        "INSERT INTO lti_platforms (name, issuer, client_id, deployments, auth_login_url, \
                         auth_token_url, jwks_url, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?) RETURNING {COLUMNS}"
                    ))
                    .bind(&p.name)
                    .bind(p.issuer.trim_end_matches('/'))
                    .bind(&p.client_id)
                    .bind(serde_json::to_string(&p.deployments).unwrap_or_default())
                    .bind(&p.auth_login_url)
                    .bind(&p.auth_token_url)
                    .bind(&p.jwks_url)
                    .bind(crate::time::now_rfc3339())
                    .fetch_one(&mut *c)
                    .await;
                    match r {
                        Ok(r) => Ok(Ok(row(&r))),
                        Err(sqlx::Error::Database(d)) if d.is_unique_violation() => Ok(Err(LtiError::Invalid {
                            field: "client_id",
                            reason: "this issuer and client id are registered already".into(),
                        })),
                        Err(e) => Err(e),
                    }
                })
            })
            .await?;
        r
    }

    pub async fn platforms(&self) -> Result<Vec<Platform>, LtiError> {
        let rows = sqlx::query(&format!("SELECT {COLUMNS} FROM lti_platforms ORDER BY id"))
            .fetch_all(self.store.reader())
            .await?;
        Ok(rows.iter().map(row).collect())
    }

    pub async fn platform(&self, id: i64) -> Result<Option<Platform>, LtiError> {
        let r = sqlx::query(&format!("SELECT {COLUMNS} FROM lti_platforms WHERE id = ?"))
            .bind(id)
            .fetch_optional(self.store.reader())
            .await?;
        Ok(r.as_ref().map(row))
    }

    /// The platform of `issuer` (and `client_id`, when the platform names it; it must when
    /// one issuer has several registrations).
    pub async fn platform_of(&self, issuer: &str, client_id: Option<&str>) -> Result<Platform, LtiError> {
        let all: Vec<Platform> =
            self.platforms().await?.into_iter().filter(|p| p.issuer == issuer.trim_end_matches('/')).collect();
        let found: Vec<&Platform> = match client_id {
            Some(c) => all.iter().filter(|p| p.client_id == c).collect(),
            None => all.iter().collect(),
        };
        match found.as_slice() {
            [p] => Ok((*p).clone()),
            [] => Err(LtiError::Unknown(format!(
                "no LMS is registered with issuer {issuer:?}{}; an admin registers it (POST /api/v1/lti/platforms)",
                client_id.map(|c| format!(" and client id {c:?}")).unwrap_or_default()
            ))),
            _ => Err(LtiError::Refused(
                "client_id: this issuer has several registrations; the login must name one".into(),
            )),
        }
    }

    pub async fn remove_platform(&self, id: i64) -> Result<bool, LtiError> {
        let n = self
            .store
            .write_ok(move |c| {
                Box::pin(async move {
                    sqlx::query("UPDATE courses SET lti_platform = NULL WHERE lti_platform = ?")
                        .bind(id)
                        .execute(&mut *c)
                        .await?;
                    let r = sqlx::query("DELETE FROM lti_platforms WHERE id = ?").bind(id).execute(&mut *c).await?;
                    Ok(r.rows_affected())
                })
            })
            .await?;
        Ok(n > 0)
    }
}
