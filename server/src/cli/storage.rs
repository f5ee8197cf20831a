//! The storage commands an operator runs beside (or without) a serving gateway: `backup`
//! (a consistent copy while it writes), `prune` (the retention policy by hand) and `verify`
//! (replay a record and check it bit for bit, for CI).
#![allow(clippy::print_stdout)]

use std::path::PathBuf;

use clap::Args;

use crate::domain::ExperimentId;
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

#[derive(Debug, Clone, Args)]
pub struct VerifyArgs {
    /// The gateway's data directory.
    #[arg(long, env = "RIG_GATEWAY_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// The config file, to know which rigs are real arms (their runs are not replayable).
    #[arg(long, env = "RIG_GATEWAY_CONFIG")]
    pub config: Option<PathBuf>,
    /// The experiment's id.
    pub id: i64,
}

/// `verify ID`: 0 identical, 1 not, 2 cannot be replayed (printed on stderr).
pub async fn verify(a: &VerifyArgs) -> Result<i32, StoreError> {
    let store = Store::open_existing(&a.data_dir).await?;
    let Some(row) = store.get(ExperimentId(a.id)).await? else {
        eprintln!("no experiment {} in {}", a.id, a.data_dir.display());
        return Ok(2);
    };
    let hardware = match &a.config {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| StoreError::Write(format!("{}: {e}", path.display())))?;
            hardware_rigs(&text).contains(&row.rig)
        }
        None => false,
    };
    match crate::workflow::replay::replay(&store, &row, hardware).await {
        Ok(r) => {
            println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
            Ok(if r.identical { 0 } else { 1 })
        }
        Err(crate::workflow::WorkflowError::Store(e)) => Err(e),
        Err(e) => {
            eprintln!("experiment {} cannot be replayed: {e}", a.id);
            Ok(2)
        }
    }
}

/// The ids of the `[[rigs]]` of a config file whose kind is a real arm.
fn hardware_rigs(toml_text: &str) -> Vec<String> {
    let v: toml::Value = toml_text.parse().unwrap_or(toml::Value::Table(Default::default()));
    v.get("rigs")
        .and_then(|r| r.as_array())
        .map(|rigs| {
            rigs.iter()
                .filter(|r| matches!(r.get("kind").and_then(|k| k.as_str()), Some("udp" | "serial")))
                .filter_map(|r| r.get("id").and_then(|i| i.as_str()).map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

pub async fn backup(a: &BackupArgs) -> Result<i32, BackupError> {
    let b = copy(&a.data_dir.join("gateway.sqlite"), &a.path).await?;
    println!("backed up {} bytes to {} in {:.2} s (checked with quick_check)", b.bytes, b.path.display(), b.seconds);
    Ok(0)
}

pub async fn prune(a: &PruneArgs) -> Result<i32, StoreError> {
    let store = Store::open_existing(&a.data_dir).await?;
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
