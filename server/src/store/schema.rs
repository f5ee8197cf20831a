//! The database schema: the migrations in `migrations/`, embedded in the binary.
//!
//! They are listed here by hand rather than through `sqlx::migrate!`: that macro pulls a
//! second build of sqlx and of SQLite itself into the build (for the compiler's host), which
//! was over a minute of a cold build on a 2-core machine. The version and description are the
//! ones `sqlx::migrate!` derives from the file name and the checksum is the same SHA-384 of the
//! file, so a database migrated by either is recognised by the other
//! (`store::tests::schema_matches_the_migration_files` checks the list against the folder).

use std::borrow::Cow;

use sqlx::migrate::{Migration, MigrationType, Migrator};

/// Each migration's file name and text, in order.
pub(crate) const FILES: &[(&str, &str)] = &[
    ("0001_init.sql", include_str!("../../../migrations/0001_init.sql")),
    ("0002_layout_and_probe.sql", include_str!("../../../migrations/0002_layout_and_probe.sql")),
    ("0003_retention.sql", include_str!("../../../migrations/0003_retention.sql")),
    ("0004_accounts.sql", include_str!("../../../migrations/0004_accounts.sql")),
    ("0005_bookings.sql", include_str!("../../../migrations/0005_bookings.sql")),
    ("0006_twin.sql", include_str!("../../../migrations/0006_twin.sql")),
    ("0007_models.sql", include_str!("../../../migrations/0007_models.sql")),
    ("0008_replay.sql", include_str!("../../../migrations/0008_replay.sql")),
    ("0009_user_lifecycle.sql", include_str!("../../../migrations/0009_user_lifecycle.sql")),
    ("0010_camera.sql", include_str!("../../../migrations/0010_camera.sql")),
    ("0011_classes.sql", include_str!("../../../migrations/0011_classes.sql")),
];

/// One migration as sqlx's own resolver would read it from `file` (`NNNN_words.sql`).
fn migration(file: &'static str, sql: &'static str) -> Migration {
    let (version, rest) = file.split_once('_').unwrap_or((file, ""));
    // The names are constants checked by a unit test; a bad one would be version 0.
    let version = version.parse().unwrap_or(0);
    let description = rest.trim_end_matches(".sql").replace('_', " ");
    Migration::new(
        version,
        Cow::Owned(description),
        MigrationType::Simple,
        Cow::Borrowed(sql),
        sql.starts_with("-- no-transaction"),
    )
}

/// The migrator for the gateway's schema.
pub(crate) fn migrator() -> Migrator {
    Migrator { migrations: Cow::Owned(FILES.iter().map(|(f, s)| migration(f, s)).collect()), ..Migrator::DEFAULT }
}
