//! rig-gateway: the HTTP face of the flexible-arm rig.
//!
//! `app(state)` is the whole router (testable with `oneshot`); `serve` builds the state from
//! a [`config::Config`] and runs until the shutdown future resolves, then stops every rig
//! safely and records running experiments as aborted.

pub mod api;
pub mod cli;
pub mod config;
pub mod dto;
pub mod error;
pub mod export;
pub mod extract;
pub mod jobs;
pub mod rig;
pub mod store;
pub mod time;

use std::collections::HashMap;
use std::future::Future;
use std::sync::Arc;

use axum::extract::DefaultBodyLimit;
use axum::Router;
use tokio::net::TcpListener;

use crate::config::Config;
use crate::error::ApiError;
use crate::jobs::Jobs;
use crate::rig::Rig;
use crate::store::Store;

/// Shared state of the gateway.
#[derive(Debug, Clone)]
pub struct AppState {
    pub jobs: Arc<Jobs>,
    pub config: Arc<Config>,
}

impl AppState {
    /// Opens the store, starts the rigs and the job workers.
    pub async fn start(config: Config) -> anyhow::Result<Self> {
        let store = Store::open(&config.data_dir).await?;
        let mut rigs = HashMap::new();
        for rc in &config.rigs {
            let rig = Rig::start(rc, config.rt_priority, config.heartbeat_ms, store.sink())?;
            let rt = rig.snapshot().rt;
            if config.rt_priority.is_some() && !(rt.fifo && rt.mlock) {
                tracing::warn!(
                    rig = %rc.id,
                    fifo = rt.fifo,
                    fifo_error = rt.fifo_error.unwrap_or(""),
                    mlock = rt.mlock,
                    mlock_error = rt.mlock_error.unwrap_or(""),
                    "the loop runs without full real-time scheduling; timing may suffer"
                );
            }
            rigs.insert(rc.id.clone(), rig);
        }
        let jobs = Jobs::new(store, rigs, config.workers);
        jobs.start().await?;
        Ok(Self { jobs, config: Arc::new(config) })
    }

    /// Aborts running experiments, records them, stops the rigs.
    pub async fn shutdown(&self) {
        self.jobs.shutdown().await;
        let rigs: Vec<Arc<Rig>> = self.jobs.rigs().values().cloned().collect();
        let _ = tokio::task::spawn_blocking(move || {
            for r in rigs {
                r.shutdown();
            }
        })
        .await;
        let _ = self.jobs.store().flush().await;
    }
}

/// The router.
pub fn app(state: AppState) -> Router {
    let limit = state.config.max_body_bytes;
    api::routes()
        .fallback(|| async { ApiError::NotFound("no such route".into()) })
        .layer(DefaultBodyLimit::max(limit))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

/// Serves `app` on `listener` until `shutdown` resolves, then shuts the gateway down safely.
pub async fn run(
    listener: TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    axum::serve(listener, app(state.clone())).with_graceful_shutdown(shutdown).await?;
    tracing::info!("shutting down: stopping experiments safely");
    state.shutdown().await;
    tracing::info!("stopped");
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}
