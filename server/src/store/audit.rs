//! The audit log's one write: an entry, and the pruning that keeps the log bounded. Most
//! entries are written by `Accounts::audit` in a savepoint of their own; a submission's is
//! written by the record's insert, in the same statement list, so the record and the entry
//! that says who submitted it are stored together or not at all, and the submission costs the
//! writer one op, not two (issue 30).

use sqlx::SqliteConnection;

use crate::time::now_rfc3339;

/// What the new record's id is written as in an entry that [`super::NewExperiment`]
/// carries: the id is known only once the row exists.
pub const NEW_ID: &str = "{id}";

/// An audit-log entry: who did what, on what, from where. Each field is already bounded
/// (`Accounts::audit_entry`).
#[derive(Debug, Clone)]
pub struct AuditEntry {
    pub actor: String,
    pub action: String,
    /// What it acted on; in an entry a new record carries, [`NEW_ID`] stands for its id.
    pub target: Option<String>,
    pub origin: Option<String>,
    pub detail: Option<String>,
    /// Before this entry, remove the entries older than this (stored time) and those beyond
    /// the newest `.1`: done every so many entries, not on each.
    pub prune: Option<(String, i64)>,
}

/// Removes what [`AuditEntry::prune`] names.
pub(super) const PRUNE: &str = "DELETE FROM audit_log WHERE at < ? OR id <= (SELECT MAX(id) FROM audit_log) - ?";

/// Inserts an entry; binds at, actor, action, target, origin, detail.
pub(super) const INSERT: &str =
    "INSERT INTO audit_log (at, actor, action, target, origin, detail) VALUES (?, ?, ?, ?, ?, ?)";

/// Inserts the entry of the record just inserted, whose `status_history` row was the last
/// insert: its id replaces [`NEW_ID`] in the target. Binds as [`INSERT`].
pub(super) const INSERT_FOR_NEW: &str = "INSERT INTO audit_log (at, actor, action, target, origin, detail) VALUES \
     (?, ?, ?, replace(?, '{id}', (SELECT experiment_id FROM status_history WHERE rowid = last_insert_rowid())), ?, ?)";

/// Writes `e` (and its pruning) on the writer's connection.
pub(crate) async fn write(c: &mut SqliteConnection, e: &AuditEntry) -> Result<(), sqlx::Error> {
    if let Some((oldest, keep)) = &e.prune {
        sqlx::query(PRUNE).bind(oldest).bind(keep).execute(&mut *c).await?;
    }
    sqlx::query(INSERT)
        .bind(now_rfc3339())
        .bind(&e.actor)
        .bind(&e.action)
        .bind(&e.target)
        .bind(&e.origin)
        .bind(&e.detail)
        .execute(&mut *c)
        .await?;
    Ok(())
}
