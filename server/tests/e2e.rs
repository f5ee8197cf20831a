//! The gateway's end-to-end tests: each module starts the real `rig-gateway` binary on a
//! loopback port (port 0) with its own data directory and talks to it as its users do (HTTP,
//! WebSocket, Zenoh, the Python clients, the dashboard in Chromium). One test binary, not
//! one per file: each file would otherwise compile and link the support and the client
//! crates again (see BENCHMARKS.md, "Build and CI time"). `cargo test --release --test e2e
//! http::` runs one module (after `./test.sh` has made the `.venv` some modules use).

mod common;

mod accounts;
mod auth;
mod browser;
mod camera;
mod classes;
mod contract;
mod deploy;
mod fleet;
mod hardware;
mod http;
mod interop;
mod lease;
mod live;
mod matrix;
mod proxy;
mod security;
mod storage;
mod tools;
mod workflow;
mod zenoh_security;
