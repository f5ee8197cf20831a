//! The command line: its arguments ([`args`]), the one-shot commands ([`commands`]: `run`
//! headless, `submit` to a gateway) and the storage commands ([`storage`]: `backup`,
//! `prune`), accounts ([`accounts`]: `user`, `token`) and the configuration ([`config`]:
//! `config example`, `config check`). `serve` itself is [`crate::run`].

pub mod accounts;
pub mod args;
pub mod commands;
pub mod config;
pub mod storage;

/// Logs to stderr, filtered by `RIG_GATEWAY_LOG` (tracing's `EnvFilter` directives; by
/// default `info,tower_http=warn`): as text, coloured only when stderr is a terminal (a
/// journal or a log file gets no escape codes), or as one JSON object a line. Here rather
/// than in `main.rs` so that the subscriber's generic code is compiled with the library,
/// once.
pub fn init_logging(format: crate::config::LogFormat) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_env("RIG_GATEWAY_LOG")
        .unwrap_or_else(|_| "info,tower_http=warn".into());
    let fmt = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match format {
        crate::config::LogFormat::Json => fmt.json().init(),
        crate::config::LogFormat::Text => fmt.with_ansi(std::io::stderr().is_terminal()).init(),
    }
}
