//! The command line: its arguments ([`args`]), the one-shot commands ([`commands`]: `run`
//! headless, `submit` to a gateway) and the storage commands ([`storage`]: `backup`,
//! `prune`) and accounts ([`accounts`]: `user`, `token`). `serve` itself is [`crate::run`].

pub mod accounts;
pub mod args;
pub mod commands;
pub mod storage;
