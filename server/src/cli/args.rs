//! The command line: `rig-gateway [serve]`, `run`, `submit`, `backup`, `prune`, `verify`,
//! `user`, `token`, `config`, `check-rt`, `health`. Parsed by clap; every choice is a `ValueEnum`, so
//! `--help` lists the values and a typo is refused with them.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

pub use crate::config::ServeArgs;
use crate::dto::{ControllerDto, PlantDto, RunMode};

/// rig-gateway: remote experiments on a single-link flexible arm (simulated or real).
#[derive(Debug, Parser)]
#[command(name = "rig-gateway", version, about, long_about = None, args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// `rig-gateway` alone serves with these flags; a subcommand takes its own.
    #[command(flatten)]
    pub serve: ServeArgs,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the gateway (the default).
    Serve(ServeArgs),
    /// Run one simulated experiment without a server; print its metrics as JSON.
    Run(RunArgs),
    /// Submit an experiment to a running gateway; with --wait, wait for it and exit non-zero
    /// unless it succeeded.
    Submit(SubmitArgs),
    /// Copy the database consistently, also while the gateway runs (checked, then renamed
    /// into place; an interrupted copy leaves only PATH.partial).
    Backup(super::storage::BackupArgs),
    /// Remove the samples of old experiments (their records and metrics stay).
    Prune(super::storage::PruneArgs),
    /// Accounts: add, list, disable, enable, passwd, reset, remove users; import a class roster.
    #[command(subcommand)]
    User(super::accounts::UserCommand),
    /// The configuration: print a complete commented example, or check a file.
    #[command(subcommand)]
    Config(super::config::ConfigCommand),
    /// API tokens: create (printed once), revoke.
    #[command(subcommand)]
    Token(super::accounts::TokenCommand),
    /// Replay a stored experiment from its record and check that its samples come out the
    /// same bit for bit. Prints the verdict as JSON; exits 0 if identical, 1 if not, 2 if it
    /// cannot be replayed.
    Verify(super::storage::VerifyArgs),
    /// Can this host give a real rig's loop SCHED_FIFO, locked memory and a quiet core?
    /// Prints each check and what to change; exits 1 if the loop could not run real-time.
    CheckRt(CheckRtArgs),
    /// Is a gateway up and ready (`GET /api/v1/health`)? Exits 0 if ready, 1 if not or
    /// unreachable: a container's or a supervisor's health check, with no curl needed.
    Health(HealthArgs),
}

/// `health` flags.
#[derive(Debug, Clone, Args)]
pub struct HealthArgs {
    /// Gateway URL.
    #[arg(long, env = "RIG_GATEWAY_URL", default_value = "http://127.0.0.1:8080")]
    pub url: String,
    /// Give up after this many seconds, 1-60.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=60))]
    pub timeout_s: u64,
}

/// `check-rt` flags.
#[derive(Debug, Clone, Args)]
pub struct CheckRtArgs {
    /// The SCHED_FIFO priority to try, 1-99 (the gateway's rt_priority).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub priority: i32,
    /// Print the checks as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Experiment flags shared by `run` and `submit`.
#[derive(Debug, Clone, Args)]
pub struct ExperimentArgs {
    #[arg(long, value_enum, default_value_t = ControllerDto::Irc)]
    pub controller: ControllerDto,
    /// Gains as JSON, e.g. '{"kc":0.7,"df":1.0}' (missing keys take the paper's values).
    #[arg(long)]
    pub gains_json: Option<String>,
    /// Payload mass, kg (0..=0.3).
    #[arg(long, default_value_t = 0.0)]
    pub payload_kg: f64,
    /// Payload inertia, kg m^2 (0..=0.01).
    #[arg(long, default_value_t = 0.0)]
    pub payload_inertia: f64,
    #[arg(long, value_enum, default_value_t = PlantDto::Table1)]
    pub plant: PlantDto,
    /// Trajectory as JSON, e.g. '{"kind":"bezier","order":4,"target_rad":0.5,"duration_s":1}'.
    #[arg(long)]
    pub trajectory_json: Option<String>,
    /// Record length, s (0.002..=600).
    #[arg(long, default_value_t = 5.0)]
    pub duration_s: f64,
    /// Seed of the simulated sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub experiment: ExperimentArgs,
    /// Write every sample as CSV (with the metadata header) to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct SubmitArgs {
    /// Gateway URL.
    #[arg(long, env = "RIG_GATEWAY_URL", default_value = "http://127.0.0.1:8080")]
    pub url: String,
    /// API token (`rig-gateway token create --user NAME`).
    #[arg(long, env = "RIG_GATEWAY_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Rig id.
    #[arg(long, default_value = "sim")]
    pub rig: String,
    #[arg(long, value_enum, default_value_t = RunMode::Batch)]
    pub pacing: RunMode,
    #[arg(long)]
    pub owner: Option<String>,
    #[command(flatten)]
    pub experiment: ExperimentArgs,
    /// Wait for the experiment to end; exit code 0 only if it succeeded.
    #[arg(long)]
    pub wait: bool,
    /// Write the samples as CSV to this file once it has ended (implies --wait).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serve_flags_beside_a_subcommand_are_refused_and_choices_are_enums() {
        assert!(Cli::try_parse_from(["rig-gateway", "--listen", "127.0.0.1:1", "run"]).is_err());
        let c = Cli::try_parse_from(["rig-gateway", "run", "--controller", "irc-classic", "--plant", "eq24"]).unwrap();
        let Some(Command::Run(r)) = c.command else { panic!("not run") };
        assert_eq!((r.experiment.controller, r.experiment.plant), (ControllerDto::IrcClassic, PlantDto::Eq24));
        let e = Cli::try_parse_from(["rig-gateway", "run", "--controller", "lqr"]).unwrap_err().to_string();
        assert!(e.contains("irc-classic"), "{e}");
        assert!(Cli::try_parse_from(["rig-gateway", "submit", "--pacing", "fast"]).is_err());
    }
}
