//! `rig-gateway user ...` and `rig-gateway token ...`: accounts from the command line, also
//! while the gateway runs (they write the same database; the gateway sees a change at the
//! next request).
#![allow(clippy::print_stdout)]

use std::io::Read;
use std::path::PathBuf;

use clap::{Args, Subcommand};

use crate::auth::principal::Scopes;
use crate::auth::{Accounts, AuthError, Role};
use crate::config::{Config, ServeArgs};
use crate::store::Store;

/// Where the database is: like `serve`, `--data-dir` or the `data_dir` of `--config`.
#[derive(Debug, Clone, Args)]
pub struct Place {
    /// The gateway's data directory [default: ./data].
    #[arg(long, env = "RIG_GATEWAY_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    /// The gateway's TOML configuration (its data_dir is used).
    #[arg(long, env = "RIG_GATEWAY_CONFIG")]
    pub config: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RoleArg {
    Student,
    Instructor,
    Admin,
}

impl From<RoleArg> for Role {
    fn from(r: RoleArg) -> Self {
        match r {
            RoleArg::Student => Role::Student,
            RoleArg::Instructor => Role::Instructor,
            RoleArg::Admin => Role::Admin,
        }
    }
}

#[derive(Debug, Clone, Subcommand)]
pub enum UserCommand {
    /// Add a user; without --password-stdin a random password is printed once.
    Add {
        name: String,
        #[arg(long, value_enum)]
        role: RoleArg,
        /// Read the password from standard input (at least 8 characters).
        #[arg(long)]
        password_stdin: bool,
        #[command(flatten)]
        place: Place,
    },
    /// List users, their roles and live token counts.
    List {
        #[command(flatten)]
        place: Place,
    },
    /// Disable a user: their tokens and sessions stop working at once.
    Disable {
        name: String,
        #[command(flatten)]
        place: Place,
    },
}

#[derive(Debug, Clone, Subcommand)]
pub enum TokenCommand {
    /// Create an API token for a user; it is printed once (only its hash is kept).
    Create {
        #[arg(long)]
        user: String,
        /// Comma-separated: experiments:read, experiments:write, rigs:control, ops:read, admin
        /// [default: all of them; admin acts only for admins].
        #[arg(long)]
        scopes: Option<String>,
        /// Expire after this many days, 1-3650 [default: never].
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=3650))]
        expires_days: Option<u32>,
        #[command(flatten)]
        place: Place,
    },
    /// Revoke a token by its prefix (the 8 characters after `rgw_`, or the whole token).
    Revoke {
        prefix: String,
        #[command(flatten)]
        place: Place,
    },
}

/// Why an account command failed.
#[derive(Debug, thiserror::Error)]
pub enum AccountCliError {
    #[error(transparent)]
    Auth(#[from] AuthError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error("{0}")]
    Usage(String),
}

async fn open(place: &Place) -> Result<Accounts, AccountCliError> {
    let args = ServeArgs { data_dir: place.data_dir.clone(), config: place.config.clone(), ..ServeArgs::default() };
    let dir = Config::load(&args)?.data_dir;
    // Opening the store creates or migrates the database like the gateway does.
    let store = Store::open(&dir).await?;
    Ok(Accounts::new(store))
}

pub async fn user(cmd: &UserCommand) -> Result<i32, AccountCliError> {
    match cmd {
        UserCommand::Add { name, role, password_stdin, place } => {
            let a = open(place).await?;
            let (password, shown) = if *password_stdin {
                let mut s = String::new();
                std::io::stdin().read_to_string(&mut s).map_err(|e| AccountCliError::Usage(format!("stdin: {e}")))?;
                (s.trim_end_matches(['\n', '\r']).to_string(), false)
            } else {
                (crate::auth::secret::random_hex(12), true)
            };
            a.add_user(name, (*role).into(), &password).await?;
            a.audit("cli", "user.add", Some(name), None, Some(Role::from(*role).as_str())).await;
            if shown {
                println!("user {name} ({}) added; password (shown once): {password}", Role::from(*role).as_str());
            } else {
                println!("user {name} ({}) added", Role::from(*role).as_str());
            }
        }
        UserCommand::List { place } => {
            let a = open(place).await?;
            println!("{:<24} {:<10} {:<8} {:>6}  created", "name", "role", "state", "tokens");
            for u in a.list_users().await? {
                let state = if u.disabled { "disabled" } else { "active" };
                println!("{:<24} {:<10} {:<8} {:>6}  {}", u.name, u.role.as_str(), state, u.tokens, u.created_at);
            }
        }
        UserCommand::Disable { name, place } => {
            let a = open(place).await?;
            a.disable_user(name).await?;
            a.audit("cli", "user.disable", Some(name), None, None).await;
            println!("user {name} disabled; their tokens and sessions no longer work");
        }
    }
    Ok(0)
}

pub async fn token(cmd: &TokenCommand) -> Result<i32, AccountCliError> {
    match cmd {
        TokenCommand::Create { user, scopes, expires_days, place } => {
            let scopes = match scopes {
                Some(s) => Scopes::parse(s).map_err(|e| AccountCliError::Usage(format!("--scopes: {e}")))?,
                None => Scopes::all(),
            };
            let a = open(place).await?;
            let t = a.create_token(user, scopes, *expires_days).await?;
            a.audit("cli", "token.create", Some(user), None, Some(&scopes.names().join(","))).await;
            // The token alone on stdout, so scripts can capture it: TOKEN=$(rig-gateway token create ...)
            println!("{t}");
            eprintln!("token for {user} ({}) created; it is shown only this once", scopes.names().join(", "));
        }
        TokenCommand::Revoke { prefix, place } => {
            let a = open(place).await?;
            if !a.revoke_token(prefix).await? {
                return Err(AccountCliError::Usage(format!("no live token with prefix {prefix:?}")));
            }
            a.audit("cli", "token.revoke", Some(prefix), None, None).await;
            println!("token {prefix} revoked");
        }
    }
    Ok(0)
}
