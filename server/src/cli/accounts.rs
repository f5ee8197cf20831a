//! `rig-gateway user ...` and `rig-gateway token ...`: accounts from the command line, also
//! while the gateway runs (they write the same database; the gateway sees a change at the
//! next request).
#![allow(clippy::print_stdout)]

use std::io::Read;
use std::path::PathBuf;

use clap::{Args, Subcommand};

use crate::auth::lifecycle::{parse_roster, Heir};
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
    /// Make the database if the directory has none yet, as the gateway's first start would
    /// (to add a class before the first start). Without it, a directory that holds no
    /// gateway database is refused, naming it.
    #[arg(long)]
    pub init: bool,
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
        /// Their e-mail address (shown to staff).
        #[arg(long)]
        email: Option<String>,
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
    /// Enable a disabled user again.
    Enable {
        name: String,
        #[command(flatten)]
        place: Place,
    },
    /// Set a user's password; without --password-stdin a random one is printed once. Their
    /// browser sessions end.
    Passwd {
        name: String,
        /// Read the password from standard input (at least 8 characters).
        #[arg(long)]
        password_stdin: bool,
        #[command(flatten)]
        place: Place,
    },
    /// Print a one-time login link (24 h) with which the user chooses a new password; their
    /// old password and earlier links stop working.
    Reset {
        name: String,
        #[command(flatten)]
        place: Place,
    },
    /// Remove a user. Their experiments, models and past bookings go to --records-to USER,
    /// or with --anonymise to the name `removed-ID`; upcoming bookings are cancelled.
    Remove {
        name: String,
        /// The user who keeps the records.
        #[arg(long, conflicts_with = "anonymise", required_unless_present = "anonymise")]
        records_to: Option<String>,
        /// Keep the records under an anonymous name instead.
        #[arg(long)]
        anonymise: bool,
        #[command(flatten)]
        place: Place,
    },
    /// Add a class from a CSV roster (header `name,role,email`; `-` reads standard input).
    /// Prints `name,role,email,login` as CSV: each new user's one-time login link (24 h),
    /// or with --passwords a random password. Users that exist already are skipped.
    Import {
        roster: PathBuf,
        /// Give each new user a random password instead of a link.
        #[arg(long)]
        passwords: bool,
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
    Ok(open_with_config(place).await?.0)
}

/// The accounts of an existing gateway database (migrated like the gateway does; never
/// created: a wrong directory is an error naming it), and the configuration (for links).
async fn open_with_config(place: &Place) -> Result<(Accounts, Config), AccountCliError> {
    let args = ServeArgs { data_dir: place.data_dir.clone(), config: place.config.clone(), ..ServeArgs::default() };
    let config = Config::load(&args)?;
    let store =
        if place.init { Store::open(&config.data_dir).await? } else { Store::open_existing(&config.data_dir).await? };
    Ok((Accounts::new(store), config))
}

/// A one-time login link: `public_url` when the config has one, else the listen address.
fn login_link(config: &Config, code: &str) -> String {
    let base = config.public_url.clone().unwrap_or_else(|| format!("http://{}", config.listen));
    crate::auth::accounts::once_url(&base, code)
}

fn read_stdin_password() -> Result<String, AccountCliError> {
    let mut s = String::new();
    std::io::stdin().read_to_string(&mut s).map_err(|e| AccountCliError::Usage(format!("stdin: {e}")))?;
    Ok(s.trim_end_matches(['\n', '\r']).to_string())
}

pub async fn user(cmd: &UserCommand) -> Result<i32, AccountCliError> {
    match cmd {
        UserCommand::Add { name, role, password_stdin, email, place } => {
            if let Some(e) = email {
                crate::auth::lifecycle::check_email(e)?;
            }
            let a = open(place).await?;
            let (password, shown) = if *password_stdin {
                (read_stdin_password()?, false)
            } else {
                (crate::auth::secret::random_hex(12), true)
            };
            a.add_user(name, (*role).into(), &password).await?;
            if email.is_some() {
                a.set_email(name, email.as_deref()).await?;
            }
            a.audit("cli", "user.add", Some(name), None, Some(Role::from(*role).as_str())).await;
            if shown {
                println!("user {name} ({}) added; password (shown once): {password}", Role::from(*role).as_str());
            } else {
                println!("user {name} ({}) added", Role::from(*role).as_str());
            }
        }
        UserCommand::List { place } => {
            let a = open(place).await?;
            println!("{:<24} {:<10} {:<8} {:>6}  {:<24} {:<32}", "name", "role", "state", "tokens", "created", "email");
            for u in a.list_users().await? {
                let state = u.state();
                let email = u.email.as_deref().unwrap_or("-");
                println!(
                    "{:<24} {:<10} {:<8} {:>6}  {:<24} {email}",
                    u.name,
                    u.role.as_str(),
                    state,
                    u.tokens,
                    u.created_at
                );
            }
        }
        UserCommand::Disable { name, place } => {
            let a = open(place).await?;
            a.disable_user(name).await?;
            a.audit("cli", "user.disable", Some(name), None, None).await;
            println!("user {name} disabled; their tokens and sessions no longer work");
        }
        UserCommand::Enable { name, place } => {
            let a = open(place).await?;
            a.enable_user(name).await?;
            a.audit("cli", "user.enable", Some(name), None, None).await;
            println!("user {name} enabled");
        }
        UserCommand::Passwd { name, password_stdin, place } => {
            let a = open(place).await?;
            let (password, shown) = if *password_stdin {
                (read_stdin_password()?, false)
            } else {
                (crate::auth::secret::random_hex(12), true)
            };
            a.set_password(name, &password).await?;
            a.audit("cli", "user.passwd", Some(name), None, None).await;
            if shown {
                println!("password of {name} set (shown once): {password}; their browser sessions ended");
            } else {
                println!("password of {name} set; their browser sessions ended");
            }
        }
        UserCommand::Reset { name, place } => {
            let (a, config) = open_with_config(place).await?;
            let code = a.reset_code(name).await?;
            a.audit("cli", "user.reset", Some(name), None, None).await;
            // The link alone on stdout, for scripts; the explanation on stderr.
            println!("{}", login_link(&config, &code));
            eprintln!("one-time login link for {name} (24 h, works once): they choose a new password there");
        }
        UserCommand::Remove { name, records_to, anonymise, place } => {
            let a = open(place).await?;
            let heir = match (records_to, anonymise) {
                (Some(h), false) => Heir::User(h.clone()),
                (None, true) => Heir::Anonymous,
                _ => return Err(AccountCliError::Usage("give --records-to USER or --anonymise".into())),
            };
            let r = a.remove_user(name, heir).await?;
            a.audit("cli", "user.remove", Some(name), None, Some(&format!("records to {}", r.heir))).await;
            println!(
                "user {name} removed; {} experiments, {} models and {} past bookings now belong to {}; {} upcoming \
                 bookings cancelled",
                r.experiments, r.models, r.bookings, r.heir, r.cancelled_bookings
            );
        }
        UserCommand::Import { roster, passwords, place } => {
            let text = if roster.as_os_str() == "-" {
                let mut s = String::new();
                std::io::stdin().read_to_string(&mut s).map_err(|e| AccountCliError::Usage(format!("stdin: {e}")))?;
                s
            } else {
                std::fs::read_to_string(roster)
                    .map_err(|e| AccountCliError::Usage(format!("{}: {e}", roster.display())))?
            };
            let rows = parse_roster(&text)?;
            let (a, config) = open_with_config(place).await?;
            let existing: Vec<String> = a.list_users().await?.into_iter().map(|u| u.name).collect();
            println!("name,role,email,login");
            let (mut added, mut skipped) = (0, 0);
            for r in rows {
                if existing.contains(&r.name) {
                    eprintln!("{}: exists already, skipped", r.name);
                    skipped += 1;
                    continue;
                }
                let login = if *passwords {
                    let pw = crate::auth::secret::random_hex(12);
                    a.add_user(&r.name, r.role, &pw).await?;
                    if let Some(e) = &r.email {
                        a.set_email(&r.name, Some(e)).await?;
                    }
                    pw
                } else {
                    login_link(&config, &a.add_with_link(&r.name, r.role, r.email.as_deref()).await?)
                };
                a.audit("cli", "user.add", Some(&r.name), None, Some(r.role.as_str())).await;
                println!("{},{},{},{login}", r.name, r.role.as_str(), r.email.as_deref().unwrap_or(""));
                added += 1;
            }
            eprintln!("{added} users added, {skipped} skipped; the logins above are shown only this once");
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
