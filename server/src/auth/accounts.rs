//! Users, tokens, sessions and the audit log in SQLite (tables of `migrations/0004_accounts.sql`).
//!
//! The gateway and the `user` / `token` commands share this, so an admin can add a student or
//! revoke a token while the gateway runs: every request looks its credential up here (an
//! indexed read), so a revocation holds from the next request on.
//!
//! Reads use the store's read-only pool; every write goes through the store's one writer
//! ([`Store::write`]), so a full disk or a read-only file during a login or a grant is
//! handled like any other storage fault (507 / 503, counted, healed by the next commit).

use sqlx::Row;

use super::principal::{Principal, Role, Scopes};
use super::secret::{hash_password, new_token, random_hex, same, sha256, token_prefix, verify_password};
use crate::domain::ExperimentId;
use crate::store::{Store, StoreError};
use crate::time::now_rfc3339;

/// How long a browser session lasts.
pub const SESSION_HOURS: i64 = 12;
/// How long the first start's one-time login link works.
pub const ONCE_HOURS: i64 = 24;

/// Why a credential or an account change was refused.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    /// No credential, or one that does not check out (401).
    #[error("{0}")]
    Unauthenticated(String),
    /// A bad name, role, password or scope (422).
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("user {0:?} already exists")]
    Exists(String),
    #[error("no user {0:?}")]
    NoUser(String),
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    /// A write the store could not make (a storage fault, or the gateway stopping).
    #[error("{0}")]
    Store(#[from] StoreError),
    /// Every password check slot stayed taken for [`HASH_WAIT`] (503, retry).
    #[error("too many password checks at once; try again in a second")]
    Busy,
}

/// How long a login waits for one of the password-check slots before it is answered 503.
pub const HASH_WAIT: std::time::Duration = std::time::Duration::from_secs(10);
/// The audit log keeps at most this many entries, and none older than [`AUDIT_DAYS`]:
/// pruned as it is written, so it stays bounded whatever a caller sends (~20 MB at most).
pub const AUDIT_MAX_ROWS: i64 = 100_000;
pub const AUDIT_DAYS: i64 = 365;
/// The longest password a login or an account accepts (Argon2 would hash any length).
pub const MAX_PASSWORD_CHARS: usize = 1024;

/// A user, as `user list` shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UserRow {
    pub name: String,
    pub role: Role,
    pub disabled: bool,
    pub created_at: String,
    pub tokens: u64,
    pub email: Option<String>,
    /// Must choose a password (a reset or roster link not used yet).
    pub pending: bool,
}

impl UserRow {
    /// "disabled", "invited" (a one-time link not used yet) or "active".
    pub fn state(&self) -> &'static str {
        match (self.disabled, self.pending) {
            (true, _) => "disabled",
            (false, true) => "invited",
            (false, false) => "active",
        }
    }
}

/// The one-time login link of `code` at the gateway's address `base`.
pub fn once_url(base: &str, code: &str) -> String {
    format!("{base}/api/v1/auth/once?code={code}")
}

/// The accounts of one gateway database.
#[derive(Debug, Clone)]
pub struct Accounts {
    pub(super) store: Store,
    /// Password checks running at once (each Argon2id hash takes 19 MiB): a flood of logins
    /// queues here instead of growing the process by 19 MiB a request.
    hashes: std::sync::Arc<tokio::sync::Semaphore>,
    /// Audit writes so far, to prune every [`PRUNE_EVERY`]th.
    audits: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// The threads that hash, one per slot, started at the first hash.
    pool: std::sync::Arc<std::sync::OnceLock<HashPool>>,
    slots: usize,
}

type HashJob = Box<dyn FnOnce() + Send>;

/// `slots` threads taking hash jobs from one queue (the semaphore keeps it at most `slots`
/// long).
#[derive(Debug)]
struct HashPool {
    jobs: std::sync::Mutex<std::sync::mpsc::Sender<HashJob>>,
}

impl HashPool {
    fn start(slots: usize) -> Self {
        let (tx, rx) = std::sync::mpsc::channel::<HashJob>();
        let rx = std::sync::Arc::new(std::sync::Mutex::new(rx));
        for i in 0..slots {
            let rx = rx.clone();
            let spawned = std::thread::Builder::new().name(format!("password-hash-{i}")).spawn(move || loop {
                let job = match rx.lock() {
                    Ok(r) => r.recv(),
                    Err(_) => return,
                };
                match job {
                    Ok(job) => job(),
                    Err(_) => return,
                }
            });
            if let Err(e) = spawned {
                tracing::error!(error = %e, "cannot start a password-hash thread");
            }
        }
        Self { jobs: std::sync::Mutex::new(tx) }
    }
}

const PRUNE_EVERY: u64 = 256;

pub(super) fn later(hours: i64) -> String {
    let t = jiff::Timestamp::now() + jiff::SignedDuration::from_hours(hours);
    format!("{:.3}", t.round(jiff::Unit::Millisecond).unwrap_or(t))
}

/// Validates a user name: 1-64 of [A-Za-z0-9._-].
pub fn check_name(name: &str) -> Result<(), AuthError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(AuthError::Invalid {
            field: "name",
            reason: format!("must be 1-64 characters of [A-Za-z0-9._-], got {name:?}"),
        })
    }
}

/// A password an account accepts: 8 to [`MAX_PASSWORD_CHARS`] characters.
pub fn check_password(password: &str) -> Result<(), AuthError> {
    let n = password.chars().count();
    if n < 8 {
        return Err(AuthError::Invalid { field: "password", reason: "must have at least 8 characters".into() });
    }
    if n > MAX_PASSWORD_CHARS {
        return Err(AuthError::Invalid {
            field: "password",
            reason: format!("must have at most {MAX_PASSWORD_CHARS} characters, got {n}"),
        });
    }
    Ok(())
}

impl Accounts {
    /// The accounts of the store's database (its migrations made the tables).
    pub fn new(store: Store) -> Self {
        Self::with_hash_slots(store, 2)
    }

    /// [`Accounts::new`] with `slots` password checks at once (`[http] max_concurrent_logins`).
    pub fn with_hash_slots(store: Store, slots: usize) -> Self {
        Self {
            store,
            hashes: std::sync::Arc::new(tokio::sync::Semaphore::new(slots.max(1))),
            audits: std::sync::Arc::default(),
            pool: std::sync::Arc::default(),
            slots: slots.max(1),
        }
    }

    /// Runs one Argon2 computation in a slot, on one of the slots' own threads (off the
    /// async runtime). Own threads, not tokio's blocking pool: each thread's allocator keeps
    /// the 19 MiB it hashed with, so a pool that grows under a flood would keep a hash's
    /// memory per thread it ever ran on; `slots` threads keep at most `slots` of them.
    pub(super) async fn hashing<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, AuthError> {
        let permit = tokio::time::timeout(HASH_WAIT, self.hashes.clone().acquire_owned())
            .await
            .map_err(|_| AuthError::Busy)?
            .map_err(|_| AuthError::Busy)?;
        let (tx, rx) = tokio::sync::oneshot::channel();
        let job: HashJob = Box::new(move || {
            let _ = tx.send(f());
        });
        let pool = self.pool.get_or_init(|| HashPool::start(self.slots));
        pool.jobs.lock().expect("hash pool lock").send(job).map_err(|_| AuthError::Busy)?;
        let r = rx.await.map_err(|_| AuthError::Busy);
        drop(permit);
        r
    }

    pub async fn count_users(&self) -> Result<u64, AuthError> {
        let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM users").fetch_one(self.store.reader()).await?;
        Ok(n as u64)
    }

    /// Adds a user (the password hashed off the async runtime).
    pub async fn add_user(&self, name: &str, role: Role, password: &str) -> Result<(), AuthError> {
        check_name(name)?;
        check_password(password)?;
        let pw = password.to_string();
        let phc = self.hashing(move || hash_password(&pw)).await?;
        let name = name.to_string();
        self.store
            .write(move |c| {
                let (name, phc) = (name.clone(), phc.clone());
                Box::pin(async move {
                    let r =
                        sqlx::query("INSERT INTO users (name, role, password_hash, created_at) VALUES (?, ?, ?, ?)")
                            .bind(&name)
                            .bind(role.as_str())
                            .bind(phc)
                            .bind(now_rfc3339())
                            .execute(&mut *c)
                            .await;
                    match r {
                        Err(sqlx::Error::Database(d)) if d.is_unique_violation() => Ok(Err(AuthError::Exists(name))),
                        Err(e) => Err(e),
                        Ok(_) => Ok(Ok(())),
                    }
                })
            })
            .await?
    }

    pub async fn list_users(&self) -> Result<Vec<UserRow>, AuthError> {
        let rows = sqlx::query(
            "SELECT u.name, u.role, u.disabled, u.created_at, (SELECT COUNT(*) FROM tokens t WHERE t.user_id = u.id \
             AND t.revoked_at IS NULL), u.email, u.must_set_password FROM users u ORDER BY u.name",
        )
        .fetch_all(self.store.reader())
        .await?;
        Ok(rows
            .iter()
            .map(|r| UserRow {
                name: r.get(0),
                role: Role::parse(r.get::<&str, _>(1)).unwrap_or(Role::Student),
                disabled: r.get::<i64, _>(2) != 0,
                created_at: r.get(3),
                tokens: r.get::<i64, _>(4) as u64,
                email: r.get(5),
                pending: r.get::<i64, _>(6) != 0,
            })
            .collect())
    }

    /// User `name`'s role and whether it is disabled, if the user exists.
    pub async fn user_role(&self, name: &str) -> Result<Option<(Role, bool)>, AuthError> {
        let row = sqlx::query("SELECT role, disabled FROM users WHERE name = ?")
            .bind(name)
            .fetch_optional(self.store.reader())
            .await?;
        Ok(row.map(|r| (Role::parse(r.get::<&str, _>(0)).unwrap_or(Role::Student), r.get::<i64, _>(1) != 0)))
    }

    /// Whether an enabled user `name` exists.
    pub async fn user_exists(&self, name: &str) -> Result<bool, AuthError> {
        let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM users WHERE name = ? AND disabled = 0")
            .bind(name)
            .fetch_one(self.store.reader())
            .await?;
        Ok(n > 0)
    }

    /// Shares experiment `id` with `user` (read-only); sharing twice is a no-op.
    pub async fn share(&self, id: ExperimentId, user: &str) -> Result<(), AuthError> {
        let user = user.to_string();
        self.store
            .write(move |c| {
                let user = user.clone();
                Box::pin(async move {
                    sqlx::query(
                        "INSERT OR IGNORE INTO experiment_shares (experiment_id, user, created_at) VALUES (?, ?, ?)",
                    )
                    .bind(id)
                    .bind(user)
                    .bind(now_rfc3339())
                    .execute(&mut *c)
                    .await?;
                    Ok(Ok::<_, AuthError>(()))
                })
            })
            .await?
    }

    /// Stops sharing experiment `id` with `user`; false if it was not shared.
    pub async fn unshare(&self, id: ExperimentId, user: &str) -> Result<bool, AuthError> {
        let user = user.to_string();
        self.store
            .write(move |c| {
                let user = user.clone();
                Box::pin(async move {
                    let r = sqlx::query("DELETE FROM experiment_shares WHERE experiment_id = ? AND user = ?")
                        .bind(id)
                        .bind(user)
                        .execute(&mut *c)
                        .await?;
                    Ok(Ok::<_, AuthError>(r.rows_affected() > 0))
                })
            })
            .await?
    }

    /// Disables a user: their tokens and sessions stop working at once.
    pub async fn disable_user(&self, name: &str) -> Result<(), AuthError> {
        self.set_disabled(name, true).await
    }

    /// Disables (ending every session) or enables a user.
    pub(super) async fn set_disabled(&self, name: &str, disabled: bool) -> Result<(), AuthError> {
        let name = name.to_string();
        self.store
            .write(move |c| {
                let name = name.clone();
                Box::pin(async move {
                    let r = sqlx::query("UPDATE users SET disabled = ? WHERE name = ?")
                        .bind(i64::from(disabled))
                        .bind(&name)
                        .execute(&mut *c)
                        .await?;
                    if r.rows_affected() == 0 {
                        return Ok(Err(AuthError::NoUser(name)));
                    }
                    if disabled {
                        sqlx::query("DELETE FROM sessions WHERE user_id = (SELECT id FROM users WHERE name = ?)")
                            .bind(&name)
                            .execute(&mut *c)
                            .await?;
                    }
                    Ok(Ok(()))
                })
            })
            .await?
    }

    /// Creates a token for `user`; returns it (shown once: only its hash is kept).
    pub async fn create_token(
        &self,
        user: &str,
        scopes: Scopes,
        expires_days: Option<u32>,
    ) -> Result<String, AuthError> {
        let (token, prefix) = new_token();
        let (user, hash) = (user.to_string(), sha256(&token));
        let expires = expires_days.map(|d| later(24 * i64::from(d)));
        self.store
            .write(move |c| {
                let (user, prefix, hash, expires) = (user.clone(), prefix.clone(), hash.clone(), expires.clone());
                Box::pin(async move {
                    let id: Option<i64> = sqlx::query_scalar("SELECT id FROM users WHERE name = ?")
                        .bind(&user)
                        .fetch_optional(&mut *c)
                        .await?;
                    let Some(id) = id else { return Ok(Err(AuthError::NoUser(user))) };
                    sqlx::query(
                        "INSERT INTO tokens (prefix, hash, user_id, scopes, created_at, expires_at) VALUES (?, ?, ?, \
                         ?, ?, ?)",
                    )
                    .bind(prefix)
                    .bind(hash)
                    .bind(id)
                    .bind(scopes.names().join(","))
                    .bind(now_rfc3339())
                    .bind(expires)
                    .execute(&mut *c)
                    .await?;
                    Ok(Ok(()))
                })
            })
            .await??;
        Ok(token)
    }

    /// Revokes the token whose prefix is `prefix` (the 8 characters after `rgw_`).
    pub async fn revoke_token(&self, prefix: &str) -> Result<bool, AuthError> {
        let prefix = prefix.strip_prefix("rgw_").unwrap_or(prefix);
        let prefix = prefix.split('_').next().unwrap_or(prefix).to_string();
        self.store
            .write(move |c| {
                let prefix = prefix.clone();
                Box::pin(async move {
                    let r = sqlx::query("UPDATE tokens SET revoked_at = ? WHERE prefix = ? AND revoked_at IS NULL")
                        .bind(now_rfc3339())
                        .bind(prefix)
                        .execute(&mut *c)
                        .await?;
                    Ok(Ok::<_, AuthError>(r.rows_affected() > 0))
                })
            })
            .await?
    }

    /// A value that changes whenever a token is revoked, a user disabled or enabled, or a
    /// session begins or ends (`live::guard` re-checks the live sessions then).
    pub async fn revision(&self) -> Result<String, AuthError> {
        let r: String = sqlx::query_scalar(
            "SELECT (SELECT COUNT(*) FROM tokens WHERE revoked_at IS NOT NULL) || ':' || \
             (SELECT COUNT(*) FROM users WHERE disabled != 0) || ':' || (SELECT COUNT(*) FROM sessions) || ':' || \
             (SELECT COALESCE(MAX(rowid), 0) FROM sessions)",
        )
        .fetch_one(self.store.reader())
        .await?;
        Ok(r)
    }

    /// The user `user_id` as a reader of stored records (a Zenoh capability's holder):
    /// refused if the account is gone or disabled.
    pub async fn reader_by_id(&self, user_id: i64) -> Result<Principal, AuthError> {
        let row = sqlx::query("SELECT name, role, disabled FROM users WHERE id = ?")
            .bind(user_id)
            .fetch_optional(self.store.reader())
            .await?
            .ok_or_else(|| AuthError::Unauthenticated("cap: its user no longer exists".into()))?;
        if row.get::<i64, _>(2) != 0 {
            return Err(AuthError::Unauthenticated("cap: its user is disabled".into()));
        }
        Ok(Principal {
            user_id,
            name: row.get(0),
            role: Role::parse(row.get::<&str, _>(1)).unwrap_or(Role::Student),
            scopes: Scopes::parse("experiments:read").unwrap_or_default(),
            by_cookie: false,
            from: Some("zenoh".into()),
        })
    }

    /// The caller a bearer token stands for.
    pub async fn authenticate_token(&self, token: &str) -> Result<Principal, AuthError> {
        let bad = |why: &str| AuthError::Unauthenticated(why.to_string());
        let prefix = token_prefix(token).ok_or_else(|| bad("the bearer token is not a rig-gateway token"))?;
        let row = sqlx::query(
            "SELECT t.hash, t.scopes, t.expires_at, t.revoked_at, u.id, u.name, u.role, u.disabled FROM tokens t \
             JOIN users u ON u.id = t.user_id WHERE t.prefix = ?",
        )
        .bind(prefix)
        .fetch_optional(self.store.reader())
        .await?
        .ok_or_else(|| bad("unknown token"))?;
        if !same(&row.get::<Vec<u8>, _>(0), &sha256(token)) {
            return Err(bad("unknown token"));
        }
        if row.get::<Option<String>, _>(3).is_some() {
            return Err(bad("the token was revoked"));
        }
        if let Some(exp) = row.get::<Option<String>, _>(2) {
            if exp <= now_rfc3339() {
                return Err(AuthError::Unauthenticated(format!("the token expired at {exp}")));
            }
        }
        if row.get::<i64, _>(7) != 0 {
            return Err(bad("the user is disabled"));
        }
        Ok(Principal {
            user_id: row.get(4),
            name: row.get(5),
            role: Role::parse(row.get::<&str, _>(6)).unwrap_or(Role::Student),
            scopes: Scopes::parse(row.get::<&str, _>(1)).unwrap_or_default(),
            by_cookie: false,
            from: None,
        })
    }

    /// Checks a password; returns a new session cookie value and the caller.
    pub async fn login(&self, name: &str, password: &str) -> Result<(String, Principal), AuthError> {
        let bad = || AuthError::Unauthenticated("wrong user name or password".into());
        // Neither can be right, and neither costs a hash.
        if name.len() > 64 || password.chars().count() > MAX_PASSWORD_CHARS {
            return Err(bad());
        }
        let row = sqlx::query("SELECT id, role, password_hash, disabled FROM users WHERE name = ?")
            .bind(name)
            .fetch_optional(self.store.reader())
            .await?;
        // Same work for an unknown name, so timing does not tell which names exist.
        static DUMMY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
        let phc: Option<String> = row.as_ref().and_then(|r| r.get::<Option<String>, _>(2));
        let pw = password.to_string();
        let ok = self
            .hashing(move || {
                let phc = phc.unwrap_or_else(|| DUMMY.get_or_init(|| hash_password("not a password")).clone());
                verify_password(&pw, &phc)
            })
            .await?;
        let row = row.filter(|_| ok).ok_or_else(bad)?;
        if row.get::<i64, _>(3) != 0 {
            return Err(AuthError::Unauthenticated("the user is disabled".into()));
        }
        let user_id: i64 = row.get(0);
        let cookie = self.new_session(user_id, "session", SESSION_HOURS).await?;
        let role = Role::parse(row.get::<&str, _>(1)).unwrap_or(Role::Student);
        Ok((cookie, Principal { user_id, name: name.into(), role, scopes: Scopes::all(), by_cookie: true, from: None }))
    }

    pub(super) async fn new_session(&self, user_id: i64, kind: &'static str, hours: i64) -> Result<String, AuthError> {
        let secret = random_hex(32);
        let hash = sha256(&secret);
        self.store
            .write(move |c| {
                let hash = hash.clone();
                Box::pin(async move {
                    insert_session(c, &hash, user_id, kind, hours).await?;
                    Ok(Ok::<_, AuthError>(()))
                })
            })
            .await??;
        Ok(secret)
    }

    /// The caller a session cookie stands for.
    pub async fn authenticate_session(&self, cookie: &str) -> Result<Principal, AuthError> {
        let row = sqlx::query(
            "SELECT u.id, u.name, u.role, u.disabled, s.expires_at FROM sessions s JOIN users u ON u.id = s.user_id \
             WHERE s.hash = ? AND s.kind = 'session'",
        )
        .bind(sha256(cookie))
        .fetch_optional(self.store.reader())
        .await?
        .ok_or_else(|| AuthError::Unauthenticated("the session is unknown or has ended; log in again".into()))?;
        if row.get::<String, _>(4) <= now_rfc3339() || row.get::<i64, _>(3) != 0 {
            return Err(AuthError::Unauthenticated("the session has ended; log in again".into()));
        }
        Ok(Principal {
            user_id: row.get(0),
            name: row.get(1),
            role: Role::parse(row.get::<&str, _>(2)).unwrap_or(Role::Student),
            scopes: Scopes::all(),
            by_cookie: true,
            from: None,
        })
    }

    pub async fn logout(&self, cookie: &str) -> Result<(), AuthError> {
        let hash = sha256(cookie);
        self.store
            .write(move |c| {
                let hash = hash.clone();
                Box::pin(async move {
                    sqlx::query("DELETE FROM sessions WHERE hash = ?").bind(hash).execute(&mut *c).await?;
                    Ok(Ok::<_, AuthError>(()))
                })
            })
            .await?
    }

    /// On a first start (no users): creates `admin` with `password` (or a random one, then
    /// returned to be shown once) and a one-time login code. None if there are users.
    pub async fn first_admin(&self, password: Option<String>) -> Result<Option<(Option<String>, String)>, AuthError> {
        if self.count_users().await? > 0 {
            return Ok(None);
        }
        let (pw, shown) = match password {
            Some(p) => (p, None),
            None => {
                let p = random_hex(12);
                (p.clone(), Some(p))
            }
        };
        self.add_user("admin", Role::Admin, &pw).await?;
        let id: i64 =
            sqlx::query_scalar("SELECT id FROM users WHERE name = 'admin'").fetch_one(self.store.reader()).await?;
        let code = self.new_session(id, "once", ONCE_HOURS).await?;
        Ok(Some((shown, code)))
    }

    /// Trades a one-time login code for a session cookie (the code works once).
    pub async fn redeem_once(&self, code: &str) -> Result<(String, Principal), AuthError> {
        let cookie = random_hex(32);
        let (once, hash) = (sha256(code), sha256(&cookie));
        // The code's use and the session it buys, in one transaction.
        self.store
            .write(move |c| {
                let (once, hash) = (once.clone(), hash.clone());
                Box::pin(async move {
                    let user: Option<i64> = sqlx::query_scalar(
                        "DELETE FROM sessions WHERE hash = ? AND kind = 'once' AND expires_at > ? RETURNING user_id",
                    )
                    .bind(once)
                    .bind(now_rfc3339())
                    .fetch_optional(&mut *c)
                    .await?;
                    let Some(user_id) = user else {
                        return Ok(Err(AuthError::Unauthenticated(
                            "this login link was used already or has expired".into(),
                        )));
                    };
                    insert_session(c, &hash, user_id, "session", SESSION_HOURS).await?;
                    Ok(Ok(()))
                })
            })
            .await??;
        let p = self.authenticate_session(&cookie).await?;
        Ok((cookie, p))
    }

    /// Records a state change: who, what, on what, from where.
    pub async fn audit(
        &self,
        actor: &str,
        action: &str,
        target: Option<&str>,
        origin: Option<&str>,
        detail: Option<&str>,
    ) {
        // Below the storage watermark a flood of failed logins writes nothing more.
        if action == "login-failed" && self.store.space().low().is_some() {
            return;
        }
        let entry = self.audit_entry(actor, action, target, origin, detail);
        let r = self
            .store
            .write(move |c| {
                let entry = entry.clone();
                Box::pin(async move {
                    crate::store::audit::write(c, &entry).await?;
                    Ok(Ok::<_, AuthError>(()))
                })
            })
            .await;
        if let Err(e) = r {
            tracing::error!(error = %e, action, "audit log write failed");
        }
    }

    /// The entry [`Accounts::audit`] writes, for a write that stores it itself (a
    /// submission's, with its record: `NewExperiment::audit`). Each field is cut to 200
    /// characters, and every [`PRUNE_EVERY`]th entry prunes the log first.
    pub fn audit_entry(
        &self,
        actor: &str,
        action: &str,
        target: Option<&str>,
        origin: Option<&str>,
        detail: Option<&str>,
    ) -> crate::store::AuditEntry {
        // Each field bounded: whatever a caller sends, an entry stays small.
        let cut = |v: &str| match v.char_indices().nth(200) {
            Some((i, _)) => format!("{}...", &v[..i]),
            None => v.to_string(),
        };
        let prune = self.audits.fetch_add(1, std::sync::atomic::Ordering::Relaxed).is_multiple_of(PRUNE_EVERY);
        crate::store::AuditEntry {
            actor: cut(actor),
            action: cut(action),
            target: target.map(cut),
            origin: origin.map(cut),
            detail: detail.map(cut),
            prune: prune.then(|| (later(-24 * AUDIT_DAYS), AUDIT_MAX_ROWS)),
        }
    }

    /// The newest audit entries: (at, actor, action, target, origin, detail).
    pub async fn audit_log(&self, limit: u32) -> Result<Vec<AuditRow>, AuthError> {
        let rows =
            sqlx::query("SELECT at, actor, action, target, origin, detail FROM audit_log ORDER BY id DESC LIMIT ?")
                .bind(i64::from(limit))
                .fetch_all(self.store.reader())
                .await?;
        Ok(rows
            .iter()
            .map(|r| AuditRow {
                at: r.get(0),
                actor: r.get(1),
                action: r.get(2),
                target: r.get(3),
                origin: r.get(4),
                detail: r.get(5),
            })
            .collect())
    }
}

/// Inserts a session (or a one-time code) row: `hash` of its secret, for `hours`.
pub(super) async fn insert_session(
    c: &mut sqlx::SqliteConnection,
    hash: &[u8],
    user_id: i64,
    kind: &str,
    hours: i64,
) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT INTO sessions (hash, user_id, kind, created_at, expires_at) VALUES (?, ?, ?, ?, ?)")
        .bind(hash)
        .bind(user_id)
        .bind(kind)
        .bind(now_rfc3339())
        .bind(later(hours))
        .execute(&mut *c)
        .await?;
    Ok(())
}

/// One audit entry.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
pub struct AuditRow {
    pub at: String,
    pub actor: String,
    pub action: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub origin: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}
