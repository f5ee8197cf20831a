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
pub mod keys;
pub mod prom;
pub mod rig;
pub mod store;
pub mod telemetry;
pub mod time;
pub mod wire;
pub mod ws;
pub mod zenoh_io;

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
    pub live: Arc<telemetry::Live>,
    zenoh: Arc<tokio::sync::Mutex<Option<zenoh_io::ZenohIo>>>,
    /// Opens the session in client mode (waits for the router).
    zenoh_task: Arc<std::sync::Mutex<Option<tokio::task::JoinHandle<()>>>>,
}

impl AppState {
    /// Opens the store, starts the rigs and the job workers.
    pub async fn start(config: Config) -> anyhow::Result<Self> {
        let store = Store::open(&config.data_dir).await?;
        let ids: Vec<String> = config.rigs.iter().map(|r| r.id.clone()).collect();
        let live = telemetry::Live::new(&ids);
        let zenoh = (config.zenoh != zenoh_io::ZenohMode::Off).then(zenoh_io::feed);
        let feed = zenoh.as_ref().map(|z| z.0.clone());
        let mut rigs = HashMap::new();
        for rc in &config.rigs {
            let tx = live.start_hub(&rc.id, feed.clone());
            let rig =
                Rig::start(rc, config.rt_priority, config.heartbeat_ms, config.limits, store.sink(), tx, live.clone())?;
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
        let jobs = Jobs::new(store, rigs, config.workers, live.clone());
        jobs.start().await?;
        let state = Self {
            jobs,
            config: Arc::new(config),
            live,
            zenoh: Arc::new(tokio::sync::Mutex::new(None)),
            zenoh_task: Arc::new(std::sync::Mutex::new(None)),
        };
        if let Some((_, rx)) = zenoh {
            match &state.config.zenoh {
                // Our own listener: a failure is a configuration error, said at once.
                zenoh_io::ZenohMode::Listen(_) => {
                    let session = zenoh_io::open_session(&state.config.zenoh).await?;
                    state.serve_zenoh(session, rx).await?;
                }
                // A router may start after us, or restart: the rig and the HTTP API do not
                // wait for it; Zenoh comes up when the router answers.
                zenoh_io::ZenohMode::Connect(_) => {
                    let st = state.clone();
                    let task = tokio::spawn(async move {
                        let session = match zenoh_io::open_session(&st.config.zenoh).await {
                            Ok(s) => s,
                            Err(e) => return tracing::error!(error = %e, "zenoh is off"),
                        };
                        if let Err(e) = st.serve_zenoh(session, rx).await {
                            tracing::error!(error = %e, "zenoh is off");
                        }
                    });
                    *state.zenoh_task.lock().expect("zenoh task lock") = Some(task);
                }
                zenoh_io::ZenohMode::Off => {}
            }
        }
        Ok(state)
    }

    async fn serve_zenoh(
        &self,
        session: zenoh::Session,
        mut feed: tokio::sync::mpsc::Receiver<(Arc<str>, axum::body::Bytes)>,
    ) -> anyhow::Result<()> {
        // What queued while there was no session is stale: live means now.
        while feed.try_recv().is_ok() {}
        let io =
            zenoh_io::ZenohIo::serve(session, feed, keys::Keys::new(&self.config.zenoh_prefix), self.clone()).await?;
        tracing::info!("zenoh session up");
        *self.zenoh.lock().await = Some(io);
        Ok(())
    }

    /// Routers and peers of the Zenoh session, if it is up.
    pub async fn zenoh_links(&self) -> Option<(usize, usize)> {
        match self.zenoh.lock().await.as_ref() {
            Some(z) => Some(z.links().await),
            None => None,
        }
    }

    /// Aborts running experiments, records them, stops the rigs.
    pub async fn shutdown(&self) {
        self.jobs.shutdown().await;
        // Viewers get a proper close (1001 going away).
        self.live.closing.send_replace(true);
        let task = self.zenoh_task.lock().expect("zenoh task lock").take();
        if let Some(t) = task {
            t.abort();
            let _ = t.await;
        }
        if let Some(z) = self.zenoh.lock().await.take() {
            z.close().await;
        }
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

/// Kernel send buffer of every client connection. A fixed size turns off the kernel's
/// autotuning (up to 4 MB per socket): a viewer that stops reading holds at most this much
/// kernel memory before its frames start to drop (counted), and 1 000 viewers cannot pin
/// gigabytes. 128 KiB still streams a CSV export at loopback speed.
pub const SEND_BUFFER_BYTES: i32 = 128 * 1024;

fn tune(tcp: &mut tokio::net::TcpStream) {
    use std::os::fd::AsRawFd;
    let _ = tcp.set_nodelay(true);
    let v: libc::c_int = SEND_BUFFER_BYTES;
    // SAFETY: setsockopt on a valid socket fd with a pointer to a c_int of the given size.
    unsafe {
        libc::setsockopt(
            tcp.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&v as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
    }
}

/// Serves `app` on `listener` until `shutdown` resolves, then shuts the gateway down safely.
pub async fn run(
    listener: TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    use axum::serve::ListenerExt;
    let listener = listener.tap_io(tune);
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
