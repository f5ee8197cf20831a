//! The storage commands an operator runs beside (or without) a serving gateway: `backup`
//! (a consistent copy while it writes) and `prune` (the retention policy by hand).
#![allow(clippy::print_stdout)]

use std::path::PathBuf;

use clap::Args;

use crate::store::integrity::{backup as copy, BackupError};
use crate::store::{Store, StoreError};

#[derive(Debug, Clone, Args)]
pub struct BackupArgs {
    /// The gateway's data directory.
    #[arg(long, env = "RIG_GATEWAY_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// Where the copy goes (a new file; `PATH.partial` while it is written).
    pub path: PathBuf,
}

#[derive(Debug, Clone, Args)]
pub struct PruneArgs {
    /// The gateway's data directory.
    #[arg(long, env = "RIG_GATEWAY_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// Remove the samples of experiments finished more than this many days ago, 1-36500.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=36500))]
    pub older_than_days: u32,
    /// Say what would be removed, remove nothing.
    #[arg(long)]
    pub dry_run: bool,
}

pub async fn backup(a: &BackupArgs) -> Result<i32, BackupError> {
    let b = copy(&a.data_dir.join("gateway.sqlite"), &a.path).await?;
    println!("backed up {} bytes to {} in {:.2} s (checked with quick_check)", b.bytes, b.path.display(), b.seconds);
    Ok(0)
}

pub async fn prune(a: &PruneArgs) -> Result<i32, StoreError> {
    let store = Store::open(&a.data_dir).await?;
    let cutoff = crate::time::days_ago(a.older_than_days);
    let p = if a.dry_run { store.prune_plan(&cutoff).await? } else { store.prune(&cutoff).await? };
    let verb = if a.dry_run { "would remove" } else { "removed" };
    println!(
        "{verb} the samples of {} experiments finished before {cutoff}: {} samples, {:.1} MB of sample data; \
         their records and metrics stay",
        p.experiments,
        p.samples,
        p.bytes as f64 / 1e6
    );
    store.flush().await?;
    Ok(0)
}
