//! The command line: its arguments ([`args`]) and the one-shot commands ([`commands`]:
//! `run` headless, `submit` to a gateway). `serve` itself is [`crate::run`].

pub mod args;
pub mod commands;
