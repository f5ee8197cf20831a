//! Users who sign in elsewhere: an LMS's LTI launch, the university's OpenID provider. Such a
//! user is known here by (issuer, subject), which is stable at the issuer; the first sign-in
//! makes an account (no local password) with a name taken from the claims. An identity is
//! never joined to an existing account by its name or e-mail: a platform or provider that
//! says "ada@uni.edu" does not get the local account that happens to have that address.

use sqlx::Row;

use super::accounts::SESSION_HOURS;
use super::secret::{random_hex, sha256};
use super::{Accounts, AuthError, Principal, Role, Scopes};
use crate::time::now_rfc3339;

/// Who an issuer says is signing in.
#[derive(Debug, Clone)]
pub struct External {
    pub issuer: String,
    pub subject: String,
    /// Names to try for a new account, best first (preferred_username, the e-mail's local
    /// part, the name); made safe here.
    pub names: Vec<String>,
    pub email: Option<String>,
    pub role: Role,
    /// What the role means here: `Course` (an LMS's role is per course: the account is a
    /// student of the gateway, made so and left so; the course membership carries the
    /// role), `Follow` (the university's provider is the source of truth for the gateway
    /// role: set at every sign-in, raised or lowered, admin included).
    pub rule: RoleRule,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoleRule {
    Course,
    Follow,
}

/// A user name made of `s`: [A-Za-z0-9._-], at most 48 characters (room for a suffix).
fn safe_name(s: &str) -> String {
    let s: String =
        s.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '-' }).collect();
    let mut collapsed = String::with_capacity(s.len());
    for c in s.chars() {
        if !(c == '-' && collapsed.ends_with('-')) {
            collapsed.push(c);
        }
    }
    let s = collapsed.trim_matches(|c| c == '-' || c == '.').chars().take(48).collect::<String>();
    s.trim_end_matches(['-', '.']).to_string()
}

/// The candidates for a new account's name, in order; the last resort is `user-<hash>`.
pub fn candidates(x: &External) -> Vec<String> {
    let mut v: Vec<String> = x.names.iter().map(|n| safe_name(n)).filter(|n| !n.is_empty()).collect();
    v.push(format!("user-{}", &hex::encode(sha256(&format!("{}\n{}", x.issuer, x.subject)))[..10]));
    v.dedup();
    v
}

impl Accounts {
    /// The account of `x` (made at its first sign-in), without a session: a roster sync.
    pub async fn external_user(&self, x: &External) -> Result<(i64, String), AuthError> {
        let x = x.clone();
        self.store
            .write(move |c| {
                let x = x.clone();
                Box::pin(async move {
                    let row = sqlx::query(
                        "SELECT u.id, u.name, u.role, u.disabled FROM identities i JOIN users u ON u.id = i.user_id \
                         WHERE i.issuer = ? AND i.subject = ?",
                    )
                    .bind(&x.issuer)
                    .bind(&x.subject)
                    .fetch_optional(&mut *c)
                    .await?;
                    if let Some(r) = row {
                        let (id, name): (i64, String) = (r.get(0), r.get(1));
                        let now = Role::parse(r.get::<&str, _>(2)).unwrap_or(Role::Student);
                        let want = match x.rule {
                            RoleRule::Course => now,
                            RoleRule::Follow => x.role,
                        };
                        if want != now {
                            sqlx::query("UPDATE users SET role = ? WHERE id = ?")
                                .bind(want.as_str())
                                .bind(id)
                                .execute(&mut *c)
                                .await?;
                        }
                        if r.get::<i64, _>(3) != 0 {
                            return Ok(Err(AuthError::Unauthenticated(format!("the account {name:?} is disabled"))));
                        }
                        return Ok(Ok((id, name)));
                    }
                    let mut chosen = None;
                    'names: for base in candidates(&x) {
                        for k in 1..=20 {
                            let name = if k == 1 { base.clone() } else { format!("{base}-{k}") };
                            let taken: i64 =
                                sqlx::query_scalar("SELECT COUNT(*) FROM users WHERE name = ? COLLATE NOCASE")
                                    .bind(&name)
                                    .fetch_one(&mut *c)
                                    .await?;
                            if taken == 0 {
                                chosen = Some(name);
                                break 'names;
                            }
                        }
                    }
                    let name = chosen.unwrap_or_else(|| format!("user-{}", random_hex(6)));
                    let role = if x.rule == RoleRule::Course { Role::Student } else { x.role };
                    let id: i64 = sqlx::query_scalar(
                        "INSERT INTO users (name, role, password_hash, email, created_at) VALUES (?, ?, NULL, ?, ?) \
                         RETURNING id",
                    )
                    .bind(&name)
                    .bind(role.as_str())
                    .bind(&x.email)
                    .bind(now_rfc3339())
                    .fetch_one(&mut *c)
                    .await?;
                    sqlx::query(
                        "INSERT INTO identities (issuer, subject, user_id, email, created_at) VALUES (?, ?, ?, ?, ?)",
                    )
                    .bind(&x.issuer)
                    .bind(&x.subject)
                    .bind(id)
                    .bind(&x.email)
                    .bind(now_rfc3339())
                    .execute(&mut *c)
                    .await?;
                    Ok(Ok((id, name)))
                })
            })
            .await?
    }

    /// Signs `x` in: its account (made at the first sign-in) and a new session cookie.
    pub async fn sign_in_external(&self, x: &External) -> Result<(String, Principal), AuthError> {
        let (user_id, name) = self.external_user(x).await?;
        let secret = self.new_session(user_id, "session", SESSION_HOURS).await?;
        let role: String = sqlx::query_scalar("SELECT role FROM users WHERE id = ?")
            .bind(user_id)
            .fetch_one(self.store.reader())
            .await?;
        let role = Role::parse(&role).unwrap_or(Role::Student);
        Ok((secret, Principal { user_id, name, role, scopes: Scopes::all(), by_cookie: true, from: None }))
    }

    /// The subject `user_id` has at `issuer` (for a grade posted to the LMS).
    pub async fn subject_at(&self, user_id: i64, issuer: &str) -> Result<Option<String>, AuthError> {
        Ok(sqlx::query_scalar("SELECT subject FROM identities WHERE user_id = ? AND issuer = ?")
            .bind(user_id)
            .bind(issuer)
            .fetch_optional(self.store.reader())
            .await?)
    }

    /// A user's id and role by name.
    pub async fn user_id(&self, name: &str) -> Result<Option<(i64, Role)>, AuthError> {
        let r: Option<(i64, String)> = sqlx::query_as("SELECT id, role FROM users WHERE name = ?")
            .bind(name)
            .fetch_optional(self.store.reader())
            .await?;
        Ok(r.map(|(id, role)| (id, Role::parse(&role).unwrap_or(Role::Student))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_from_claims_are_made_safe_and_end_with_a_stable_fallback() {
        let x = External {
            issuer: "https://lms.example.edu".into(),
            subject: "42".into(),
            names: vec!["Ada Lovelace".into(), "ada@uni.edu".into(), "../../etc".into(), "".into()],
            email: None,
            role: Role::Student,
            rule: RoleRule::Course,
        };
        let c = candidates(&x);
        assert_eq!(&c[..3], ["Ada-Lovelace", "ada-uni.edu", "etc"]);
        assert!(c[3].starts_with("user-") && c[3].len() == 15, "{c:?}");
        assert_eq!(candidates(&x)[3], c[3], "the fallback is the same for the same identity");
        assert_eq!(safe_name(&"x".repeat(100)).len(), 48);
        assert_eq!(safe_name("Ädä 🚀 Lovelace"), "d-Lovelace", "one dash for a run of others");
    }
}
