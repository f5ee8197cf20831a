//! `rig-gateway`: serve (default), `run` one simulated experiment, `submit` one to a
//! running gateway, `backup` the database, `prune` old samples, `verify` a record by replay,
//! `user` and `token` for accounts, `config example` and `config check`, `check-rt` the host, `health` of a running gateway.
//! `rig-gateway --help` lists them all.

#![allow(clippy::print_stdout)]

use anyhow::Context;
use clap::Parser;
use server::cli::args::{CheckRtArgs, Cli, Command, ServeArgs};
use server::config::Config;

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let format = match &cli.command {
        Some(Command::Serve(a)) => a.log_format,
        None => cli.serve.log_format,
        Some(_) => None,
    };
    server::cli::init_logging(format.unwrap_or(server::config::LogFormat::Text));
    match cli.command {
        Some(Command::Run(args)) => std::process::exit(server::cli::commands::run(&args)?),
        Some(Command::Submit(args)) => exit_with(server::cli::commands::submit(&args)),
        Some(Command::Backup(args)) => exit_with(server::cli::storage::backup(&args)),
        Some(Command::Prune(args)) => exit_with(server::cli::storage::prune(&args)),
        Some(Command::Verify(args)) => exit_with(server::cli::storage::verify(&args)),
        Some(Command::User(cmd)) => exit_with(server::cli::accounts::user(&cmd)),
        Some(Command::Token(cmd)) => exit_with(server::cli::accounts::token(&cmd)),
        Some(Command::Config(cmd)) => match server::cli::config::config(&cmd) {
            Ok(code) => std::process::exit(code),
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2)
            }
        },
        Some(Command::CheckRt(args)) => std::process::exit(check_rt(&args)),
        Some(Command::Health(args)) => exit_with(server::cli::commands::health(&args)),
        Some(Command::Serve(args)) => serve(&args),
        None => serve(&cli.serve),
    }
}

/// `check-rt`: the host's real-time facts, what to change, exit 1 if a FAIL.
fn check_rt(args: &CheckRtArgs) -> i32 {
    let facts = hw::host::HostFacts::probe(args.priority);
    let checks = hw::host::assess(&facts);
    let (text, ok) = hw::host::report(&checks);
    if args.json {
        let v = serde_json::json!({"ok": ok, "checks": checks, "facts": facts});
        println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        print!("{text}");
    }
    i32::from(!ok)
}

/// Runs a one-shot command on a runtime of its own and exits with its code.
fn exit_with<E>(command: impl std::future::Future<Output = Result<i32, E>>) -> anyhow::Result<()>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let rt = tokio::runtime::Runtime::new()?;
    std::process::exit(rt.block_on(command)?)
}

/// Lets the gateway hold as many connections as the hard limit allows (one per viewer).
fn raise_fd_limit() {
    let mut l = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit/setrlimit with a valid rlimit struct.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) == 0 && l.rlim_cur < l.rlim_max {
            l.rlim_cur = l.rlim_max;
            libc::setrlimit(libc::RLIMIT_NOFILE, &l);
        }
    }
}

fn serve(args: &ServeArgs) -> anyhow::Result<()> {
    let mut config = Config::load(args)?;
    raise_fd_limit();
    // Before any thread is started: the gateway's own threads stay off the loops' cores.
    let reserved: Vec<usize> = config.rigs.iter().filter_map(|r| r.cpu).collect();
    use server::affinity::KeptOff;
    match server::affinity::keep_off(&reserved) {
        Ok(KeptOff::Narrowed(left)) => {
            tracing::info!(?reserved, ?left, "the gateway's threads are kept off the loops' CPUs")
        }
        Ok(KeptOff::AlreadyOff) => tracing::info!(?reserved, "the loops' CPUs are outside the gateway's own already"),
        Ok(KeptOff::NoneLeft) => {
            tracing::warn!(?reserved, "no CPU would be left for the gateway's threads: they share the loops' CPUs");
            no_spin(&mut config);
        }
        Ok(KeptOff::Nothing) => {}
        Err(e) => {
            tracing::warn!(?reserved, error = %e, "could not keep the gateway's threads off the loops' CPUs");
            no_spin(&mut config);
        }
    }
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async move {
        // SIGTERM and Ctrl-C are a safe stop from here on (before "listening on" is said).
        let shutdown = server::shutdown_signal();
        let listener =
            tokio::net::TcpListener::bind(config.listen).await.with_context(|| format!("cannot listen on {}", config.listen))?;
        let addr = listener.local_addr()?;
        let state = server::AppState::start(config.clone()).await?;
        tracing::info!(%addr, data_dir = %config.data_dir.display(), rigs = config.rigs.len(), workers = config.workers, "rig-gateway ready");
        // One line on stdout for scripts and tests: the address really bound.
        println!("listening on http://{addr}");
        if let Some((password, code)) = state.first_login() {
            // Shown once, like a notebook server's token: the first admin's way in (at the
            // public address when a proxy serves the gateway).
            let base = config.public_url.clone().unwrap_or_else(|| format!("http://{addr}"));
            println!("first start: user admin created; log in once at {base}/api/v1/auth/once?code={code}");
            if let Some(p) = password {
                println!("first start: admin password {p} (shown once; set RIG_GATEWAY_ADMIN_PASSWORD to choose it)");
            }
        }
        server::run(listener, state, shutdown).await?;
        Ok(())
    })
}

/// A loop whose core is shared with the gateway's threads must not spin on it (`spin_us`).
fn no_spin(config: &mut Config) {
    for r in config.rigs.iter_mut().filter(|r| r.spin_us > 0) {
        tracing::warn!(rig = %r.id, spin_us = r.spin_us, "the loop's core is shared: it sleeps to each tick instead of spinning");
        r.spin_us = 0;
    }
}
