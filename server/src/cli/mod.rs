//! The command line: its arguments ([`args`]), the one-shot commands ([`commands`]: `run`
//! headless, `submit` to a gateway) and the storage commands ([`storage`]: `backup`,
//! `prune`) and accounts ([`accounts`]: `user`, `token`). `serve` itself is [`crate::run`].

pub mod accounts;
pub mod args;
pub mod commands;
pub mod storage;

/// Logs to stderr, filtered by `RIG_GATEWAY_LOG` (tracing's `EnvFilter` directives; by
/// default `info,tower_http=warn`). Here rather than in `main.rs` so that the subscriber's
/// generic code is compiled with the library, once.
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("RIG_GATEWAY_LOG")
                .unwrap_or_else(|_| "info,tower_http=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
}
