//! `rig-gateway config example` and `rig-gateway config check`: the configuration a lab
//! starts from (every section and key at its default, `deploy/gateway.example.toml`), and
//! whether a file is valid before the service is restarted with it.
#![allow(clippy::print_stdout)]

use std::path::PathBuf;

use clap::Subcommand;

use crate::config::{Config, ConfigError, ServeArgs};

pub use crate::config::EXAMPLE;

#[derive(Debug, Clone, Subcommand)]
pub enum ConfigCommand {
    /// Print a complete, commented configuration with every key at its default (install
    /// it with `rig-gateway config example > /etc/rig-gateway/gateway.toml`).
    Example,
    /// Load a configuration as `serve` would (file, environment, defaults) and say whether
    /// it is valid; exits 0 if it is, 2 with the key at fault if not.
    Check {
        /// The TOML file to check.
        #[arg(long, env = "RIG_GATEWAY_CONFIG")]
        config: Option<PathBuf>,
    },
}

pub fn config(cmd: &ConfigCommand) -> Result<i32, ConfigError> {
    match cmd {
        ConfigCommand::Example => print!("{EXAMPLE}"),
        ConfigCommand::Check { config } => {
            let c = Config::load(&ServeArgs { config: config.clone(), ..ServeArgs::default() })?;
            let rigs: Vec<String> = c.rigs.iter().map(|r| format!("{} ({})", r.id, r.kind.as_str())).collect();
            println!(
                "configuration valid: listen {}, data_dir {}, rigs {}",
                c.listen,
                c.data_dir.display(),
                rigs.join(", ")
            );
            if let Some(u) = &c.public_url {
                println!("public_url {u}");
            }
        }
    }
    Ok(0)
}
