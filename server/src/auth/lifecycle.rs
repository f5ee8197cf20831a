//! An account's life after it is added: a new password (chosen by its holder or set by an
//! admin), a reset that hands out a one-time login link, enabling a disabled account,
//! removing one (its records stay, given to another user or to an anonymous name), and a
//! class added at once from a roster. The CLI (`rig-gateway user ...`) and the HTTP users
//! routes (`http/users.rs`) both call these.

use sqlx::Row;

use super::accounts::{check_name, check_password, insert_session, Accounts, AuthError, ONCE_HOURS};
use super::principal::Role;
use super::secret::{hash_password, random_hex, sha256};
use crate::time::now_rfc3339;

/// Who keeps a removed user's records (experiments, models and past bookings).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Heir {
    /// Another existing user.
    User(String),
    /// A name that is nobody's: `removed-{id}` (the records stay for the class's statistics
    /// and the audit, without the person's name).
    Anonymous,
}

/// What a removal did.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
pub struct Removed {
    /// Who owns the removed user's records now.
    pub heir: String,
    pub experiments: u64,
    pub models: u64,
    /// Past bookings given to the heir.
    pub bookings: u64,
    /// Upcoming bookings, cancelled.
    pub cancelled_bookings: u64,
}

/// One row of a class roster (`name,role,email`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosterRow {
    pub name: String,
    pub role: Role,
    pub email: Option<String>,
}

/// Checks an e-mail address loosely (one `@`, something on each side, no spaces, at most
/// 254 characters): it is shown to staff, never sent to.
pub fn check_email(email: &str) -> Result<(), AuthError> {
    let ok = email.len() <= 254
        && !email.contains(char::is_whitespace)
        && email.split_once('@').is_some_and(|(a, b)| !a.is_empty() && b.contains('.') && !b.contains('@'));
    if ok {
        Ok(())
    } else {
        Err(AuthError::Invalid {
            field: "email",
            reason: format!("must be an address like ada@uni.edu, got {email:?}"),
        })
    }
}

/// The fields of one CSV line: separated by `sep`, each optionally in double quotes (a
/// quote inside a quoted field doubled), trimmed.
fn fields(line: &str, sep: char) -> Vec<String> {
    let (mut out, mut cur, mut quoted, mut chars) = (Vec::new(), String::new(), false, line.chars().peekable());
    while let Some(c) = chars.next() {
        match c {
            '"' if quoted && chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            '"' => quoted = !quoted,
            c if c == sep && !quoted => out.push(std::mem::take(&mut cur).trim().to_string()),
            c => cur.push(c),
        }
    }
    out.push(cur.trim().to_string());
    out
}

/// Parses a roster as spreadsheets export it: a header naming the columns `name` and
/// `role` (and optionally `email`, in any order, any case), then one user a line; fields
/// separated by commas (or semicolons, when the header has them), optionally quoted; a
/// byte-order mark is ignored and roles may be capitalised. Every row is checked before
/// anything is added; an error names its line and field.
pub fn parse_roster(text: &str) -> Result<Vec<RosterRow>, AuthError> {
    let bad = |line: usize, why: String| AuthError::Invalid { field: "roster", reason: format!("line {line}: {why}") };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(bad(1, "empty; the first line names the columns: name,role,email".into()));
    };
    let sep = if header.contains(';') && !header.contains(',') { ';' } else { ',' };
    let cols: Vec<String> = fields(header, sep).iter().map(|c| c.to_ascii_lowercase()).collect();
    let at = |c: &str| cols.iter().position(|x| x == c);
    let (Some(n), Some(r)) = (at("name"), at("role")) else {
        return Err(bad(1, format!("the header must name the columns name and role (and email), got {header:?}")));
    };
    let e = at("email").or_else(|| at("e-mail"));
    let mut out: Vec<RosterRow> = Vec::new();
    for (i, line) in lines {
        let f = fields(line, sep);
        let get = |k: usize| f.get(k).map_or("", String::as_str);
        let name = get(n).to_string();
        check_name(&name).map_err(|err| bad(i + 1, err.to_string()))?;
        let role = Role::parse(&get(r).to_ascii_lowercase())
            .ok_or_else(|| bad(i + 1, format!("role: must be student, instructor or admin, got {:?}", get(r))))?;
        let email = e.map(get).filter(|s| !s.is_empty()).map(str::to_string);
        if let Some(m) = &email {
            check_email(m).map_err(|err| bad(i + 1, err.to_string()))?;
        }
        if out.iter().any(|o| o.name == name) {
            return Err(bad(i + 1, format!("name: {name:?} is on the roster twice")));
        }
        out.push(RosterRow { name, role, email });
    }
    Ok(out)
}

impl Accounts {
    /// Sets `name`'s password; every browser session of theirs ends (tokens stay).
    pub async fn set_password(&self, name: &str, password: &str) -> Result<(), AuthError> {
        check_password(password)?;
        let pw = password.to_string();
        let phc = self.hashing(move || hash_password(&pw)).await?;
        let name = name.to_string();
        self.store
            .write(move |c| {
                let (name, phc) = (name.clone(), phc.clone());
                Box::pin(async move {
                    let id: Option<i64> = sqlx::query_scalar(
                        "UPDATE users SET password_hash = ?, must_set_password = 0 WHERE name = ? RETURNING id",
                    )
                    .bind(phc)
                    .bind(&name)
                    .fetch_optional(&mut *c)
                    .await?;
                    let Some(id) = id else { return Ok(Err(AuthError::NoUser(name))) };
                    sqlx::query("DELETE FROM sessions WHERE user_id = ?").bind(id).execute(&mut *c).await?;
                    Ok(Ok(()))
                })
            })
            .await?
    }

    /// The holder of a session changes their own password: `current` must be right, unless
    /// they came in by a reset link (`must_set_password`). All their sessions end; the
    /// returned cookie is a fresh session for this browser.
    pub async fn change_own_password(
        &self,
        user_id: i64,
        current: Option<&str>,
        new: &str,
    ) -> Result<String, AuthError> {
        check_password(new)?;
        let row = sqlx::query("SELECT name, password_hash, must_set_password FROM users WHERE id = ?")
            .bind(user_id)
            .fetch_optional(self.store.reader())
            .await?
            .ok_or_else(|| AuthError::Unauthenticated("the account is gone".into()))?;
        let name: String = row.get(0);
        if row.get::<i64, _>(2) == 0 {
            let Some(current) = current else {
                return Err(AuthError::Invalid { field: "current", reason: "your present password is needed".into() });
            };
            let phc: Option<String> = row.get(1);
            let pw = current.to_string();
            let ok = self.hashing(move || phc.is_some_and(|phc| super::secret::verify_password(&pw, &phc))).await?;
            if !ok {
                return Err(AuthError::Invalid { field: "current", reason: "is not your present password".into() });
            }
        }
        self.set_password(&name, new).await?;
        self.new_session(user_id, "session", super::accounts::SESSION_HOURS).await
    }

    /// Whether `user_id` must choose a password (came in by a reset or roster link).
    pub async fn must_set_password(&self, user_id: i64) -> Result<bool, AuthError> {
        let v: Option<i64> = sqlx::query_scalar("SELECT must_set_password FROM users WHERE id = ?")
            .bind(user_id)
            .fetch_optional(self.store.reader())
            .await?;
        Ok(v.unwrap_or(0) != 0)
    }

    /// Enables a disabled user again (their old sessions stay ended; tokens work again
    /// unless revoked).
    pub async fn enable_user(&self, name: &str) -> Result<(), AuthError> {
        self.set_disabled(name, false).await
    }

    /// A one-time login code for `name` (valid [`ONCE_HOURS`], once): the link opens a
    /// session in which they choose a new password. Earlier links of theirs stop working,
    /// and so does the old password; a disabled user is refused.
    pub async fn reset_code(&self, name: &str) -> Result<String, AuthError> {
        let code = random_hex(32);
        let (hash, name) = (sha256(&code), name.to_string());
        self.store
            .write(move |c| {
                let (hash, name) = (hash.clone(), name.clone());
                Box::pin(async move {
                    let row: Option<(i64, i64)> = sqlx::query_as("SELECT id, disabled FROM users WHERE name = ?")
                        .bind(&name)
                        .fetch_optional(&mut *c)
                        .await?;
                    let Some((id, disabled)) = row else { return Ok(Err(AuthError::NoUser(name))) };
                    if disabled != 0 {
                        return Ok(Err(AuthError::Invalid {
                            field: "name",
                            reason: format!("{name:?} is disabled; enable the account first (user enable)"),
                        }));
                    }
                    sqlx::query("UPDATE users SET password_hash = NULL, must_set_password = 1 WHERE id = ?")
                        .bind(id)
                        .execute(&mut *c)
                        .await?;
                    sqlx::query("DELETE FROM sessions WHERE user_id = ?").bind(id).execute(&mut *c).await?;
                    insert_session(c, &hash, id, "once", ONCE_HOURS).await?;
                    Ok(Ok(()))
                })
            })
            .await??;
        Ok(code)
    }

    /// Sets (or clears) a user's e-mail address.
    pub async fn set_email(&self, name: &str, email: Option<&str>) -> Result<(), AuthError> {
        if let Some(e) = email {
            check_email(e)?;
        }
        let (name, email) = (name.to_string(), email.map(str::to_string));
        self.store
            .write(move |c| {
                let (name, email) = (name.clone(), email.clone());
                Box::pin(async move {
                    let r = sqlx::query("UPDATE users SET email = ? WHERE name = ?")
                        .bind(email)
                        .bind(&name)
                        .execute(&mut *c)
                        .await?;
                    Ok(if r.rows_affected() == 0 { Err(AuthError::NoUser(name)) } else { Ok(()) })
                })
            })
            .await?
    }

    /// Adds a user without a password: they get in by a one-time link (returned) and choose
    /// one. For a class's roster.
    pub async fn add_with_link(&self, name: &str, role: Role, email: Option<&str>) -> Result<String, AuthError> {
        check_name(name)?;
        if let Some(e) = email {
            check_email(e)?;
        }
        let code = random_hex(32);
        let (hash, name, email) = (sha256(&code), name.to_string(), email.map(str::to_string));
        self.store
            .write(move |c| {
                let (hash, name, email) = (hash.clone(), name.clone(), email.clone());
                Box::pin(async move {
                    let id: Result<i64, sqlx::Error> = sqlx::query_scalar(
                        "INSERT INTO users (name, role, password_hash, created_at, email, must_set_password) \
                         VALUES (?, ?, NULL, ?, ?, 1) RETURNING id",
                    )
                    .bind(&name)
                    .bind(role.as_str())
                    .bind(now_rfc3339())
                    .bind(email)
                    .fetch_one(&mut *c)
                    .await;
                    let id = match id {
                        Err(sqlx::Error::Database(d)) if d.is_unique_violation() => {
                            return Ok(Err(AuthError::Exists(name)))
                        }
                        r => r?,
                    };
                    insert_session(c, &hash, id, "once", ONCE_HOURS).await?;
                    Ok(Ok(()))
                })
            })
            .await??;
        Ok(code)
    }

    /// Removes user `name`: their records (experiments, models, past bookings) go to `heir`,
    /// their upcoming bookings are cancelled, what was shared with them is no longer, their
    /// tokens and sessions end, and the account is gone (the audit log keeps its history).
    /// The last enabled admin cannot be removed.
    pub async fn remove_user(&self, name: &str, heir: Heir) -> Result<Removed, AuthError> {
        let name = name.to_string();
        let now_ms = crate::time::now_ms();
        self.store
            .write(move |c| {
                let (name, heir) = (name.clone(), heir.clone());
                Box::pin(async move {
                    let row: Option<(i64, String)> = sqlx::query_as("SELECT id, role FROM users WHERE name = ?")
                        .bind(&name)
                        .fetch_optional(&mut *c)
                        .await?;
                    let Some((id, role)) = row else { return Ok(Err(AuthError::NoUser(name))) };
                    if role == "admin" {
                        let admins: i64 = sqlx::query_scalar(
                            "SELECT COUNT(*) FROM users WHERE role = 'admin' AND disabled = 0 AND id != ?",
                        )
                        .bind(id)
                        .fetch_one(&mut *c)
                        .await?;
                        if admins == 0 {
                            return Ok(Err(AuthError::Invalid {
                                field: "name",
                                reason: format!("{name:?} is the last enabled admin; add another admin first"),
                            }));
                        }
                    }
                    let heir = match heir {
                        Heir::Anonymous => format!("removed-{id}"),
                        Heir::User(h) if h == name => {
                            return Ok(Err(AuthError::Invalid {
                                field: "records",
                                reason: "the records cannot go to the user being removed".into(),
                            }))
                        }
                        Heir::User(h) => {
                            let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM users WHERE name = ?")
                                .bind(&h)
                                .fetch_one(&mut *c)
                                .await?;
                            if n == 0 {
                                return Ok(Err(AuthError::NoUser(h)));
                            }
                            h
                        }
                    };
                    let moved = |sql: &'static str| sqlx::query(sql).bind(heir.clone()).bind(name.clone());
                    let experiments = moved("UPDATE experiments SET owner = ? WHERE owner = ?").execute(&mut *c).await?;
                    let models = moved("UPDATE models SET owner = ? WHERE owner = ?").execute(&mut *c).await?;
                    let cancelled = sqlx::query(
                        "UPDATE bookings SET cancelled_at = ? WHERE holder = ? AND start_ms > ? AND cancelled_at IS NULL",
                    )
                    .bind(now_rfc3339())
                    .bind(&name)
                    .bind(now_ms)
                    .execute(&mut *c)
                    .await?;
                    let bookings = moved("UPDATE bookings SET holder = ? WHERE holder = ?").execute(&mut *c).await?;
                    sqlx::query("DELETE FROM experiment_shares WHERE user = ?").bind(&name).execute(&mut *c).await?;
                    sqlx::query("DELETE FROM tokens WHERE user_id = ?").bind(id).execute(&mut *c).await?;
                    sqlx::query("DELETE FROM sessions WHERE user_id = ?").bind(id).execute(&mut *c).await?;
                    sqlx::query("DELETE FROM users WHERE id = ?").bind(id).execute(&mut *c).await?;
                    Ok(Ok(Removed {
                        heir,
                        experiments: experiments.rows_affected(),
                        models: models.rows_affected(),
                        bookings: bookings.rows_affected().saturating_sub(cancelled.rows_affected()),
                        cancelled_bookings: cancelled.rows_affected(),
                    }))
                })
            })
            .await?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_roster_is_checked_row_by_row_before_anything_is_added() {
        let r = parse_roster("email,name,role\nada@uni.edu,ada,student\n,bob,instructor\n\n").unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!((r[0].name.as_str(), r[0].role, r[0].email.as_deref()), ("ada", Role::Student, Some("ada@uni.edu")));
        assert_eq!((r[1].role, r[1].email.as_deref()), (Role::Instructor, None));
        // As a spreadsheet saves it: a byte-order mark, quotes, semicolons, capitals.
        let r =
            parse_roster("\u{feff}\"Name\";\"Role\";\"E-mail\"\r\n\"ada\";\"Student\";\"ada@uni.edu\"\r\n").unwrap();
        assert_eq!((r[0].name.as_str(), r[0].role, r[0].email.as_deref()), ("ada", Role::Student, Some("ada@uni.edu")));
        let r = parse_roster("name,role,email\n\"bob\",INSTRUCTOR,\"bob@uni.edu\"\n").unwrap();
        assert_eq!((r[0].role, r[0].email.as_deref()), (Role::Instructor, Some("bob@uni.edu")));
        for (text, says) in [
            ("", "line 1: empty"),
            ("who,what\nada,student\n", "line 1: the header must name"),
            ("name,role\nada,teacher\n", "line 2: role: must be student"),
            ("name,role\nada smith,student\n", "line 2: name: must be 1-64"),
            ("name,role,email\nada,student,nope\n", "line 2: email: must be an address"),
            ("name,role\nada,student\nada,student\n", "line 3: name: \"ada\" is on the roster twice"),
        ] {
            let e = parse_roster(text).unwrap_err().to_string();
            assert!(e.starts_with(&format!("roster: {says}")), "{text:?}: {e}");
        }
    }
}
