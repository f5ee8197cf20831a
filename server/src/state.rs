//! The gateway's shared state ([`AppState`]): the job scheduler (which owns the store and
//! the rigs), the live hubs, the configuration and the Zenoh session. Built once by
//! [`AppState::start`]; stopped in two steps by [`AppState::stop_rigs`] (the arm first) and
//! [`AppState::shutdown`] (the rest).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use axum::extract::FromRef;

use crate::auth::Accounts;
use crate::booking::Bookings;
use crate::config::{Config, ZenohMode};
use crate::jobs::lease::Leases;
use crate::jobs::Jobs;
use crate::live::hub::BurstMessage;
use crate::live::hub::Live;
use crate::live::keys::Keys;
use crate::live::lane::Lane;
use crate::live::zenoh::{self as zio, ZenohIo};
use crate::rig::{Rig, RigDeps};
use crate::store::{Store, StoreError};

/// E-stops one user may send a minute (the first latches the fault; the rest change nothing).
pub const ESTOPS_PER_MINUTE: usize = 10;
/// Calls of the anonymous sign-in entry points (LTI login and launch, SSO login and
/// callback) one address may make a minute: a class behind one NAT launching at once fits.
pub const SIGN_INS_PER_MINUTE: usize = 300;
/// Refused sign-ins from one address written to the audit log a minute (the rest are
/// counted in the log's place by a warning): noise cannot push the log's real entries out.
pub const REFUSALS_AUDITED_PER_MINUTE: usize = 10;

/// Why the gateway could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("store: {0}")]
    Store(#[from] StoreError),
    #[error("rig {rig}: cannot start its threads: {source}")]
    Rig { rig: String, source: std::io::Error },
    #[error("zenoh: {0}")]
    Zenoh(zenoh::Error),
    #[error("jobs: {0}")]
    Jobs(String),
}

/// Shared state of the gateway.
#[derive(Debug, Clone)]
pub struct AppState {
    pub(crate) jobs: Arc<Jobs>,
    pub(crate) config: Arc<Config>,
    pub(crate) live: Arc<Live>,
    zenoh: Arc<tokio::sync::Mutex<Option<ZenohIo>>>,
    /// Opens the session in client mode (waits for the router).
    zenoh_task: Arc<std::sync::Mutex<Option<tokio::task::JoinHandle<()>>>>,
    closing: Arc<AtomicBool>,
    /// Each rig's telemetry lane to Zenoh (empty when Zenoh is off).
    lanes: Arc<Vec<Arc<Lane>>>,
    /// Users, tokens, sessions, the audit log.
    pub(crate) accounts: Accounts,
    /// Failed password logins, per account and per address.
    pub(crate) logins: Arc<crate::auth::throttle::Throttle>,
    /// E-stops per user: [`ESTOPS_PER_MINUTE`] a minute.
    pub(crate) estops: Arc<crate::auth::throttle::RateLimit>,
    /// On a first start: the generated admin password (if not given) and the one-time code.
    first_login: Option<Arc<(Option<String>, String)>>,
    /// This gateway's part in a fleet of gateways.
    pub(crate) fleet: Arc<crate::fleet::Fleet>,
    /// This gateway's Zenoh capabilities (`auth/capability.rs`).
    pub(crate) capabilities: Arc<crate::auth::capability::Capabilities>,
    /// The anonymous sign-in entry points, per address ([`SIGN_INS_PER_MINUTE`]).
    pub(crate) sign_ins: Arc<crate::auth::throttle::RateLimit>,
    /// Refused sign-ins audited, per address ([`REFUSALS_AUDITED_PER_MINUTE`]).
    pub(crate) refusals: Arc<crate::auth::throttle::RateLimit>,
    /// Courses, assignments and their grading (`classes/`).
    pub(crate) classes: crate::classes::Classes,
    /// The gateway as an LTI 1.3 tool (`lti/`).
    pub(crate) lti: Arc<crate::lti::Lti>,
    /// Single sign-on with the university's OpenID provider (`[sso]`).
    pub(crate) sso: Option<Arc<crate::auth::sso::Sso>>,
    /// The last database probe of `GET /api/v1/health` and when it was made.
    pub(crate) health_probe: Arc<tokio::sync::Mutex<Option<(std::time::Instant, crate::dto::HealthCheckDto)>>>,
}

impl FromRef<AppState> for Arc<Live> {
    fn from_ref(s: &AppState) -> Self {
        s.live.clone()
    }
}

impl AppState {
    /// Opens the store, starts the rigs and the job workers, and Zenoh.
    pub async fn start(config: Config) -> Result<Self, StartError> {
        let store = Store::open_with(&config.data_dir, &config.storage).await?;
        let capabilities = Arc::new(
            crate::auth::capability::Capabilities::open(&config.data_dir)
                .map_err(|e| StartError::Jobs(format!("the Zenoh capability key in the data directory: {e}")))?,
        );
        let accounts = Accounts::with_hash_slots(store.clone(), config.http.max_concurrent_logins);
        let admin_password = std::env::var("RIG_GATEWAY_ADMIN_PASSWORD").ok().filter(|p| !p.is_empty());
        let first_login = accounts.first_admin(admin_password).await.map_err(|e| StartError::Jobs(e.to_string()))?;
        let ids: Vec<String> = config.rigs.iter().map(|r| r.id.clone()).collect();
        let live = Live::new(&ids);
        let zenoh = (config.zenoh != ZenohMode::Off).then(zio::feed);
        let feed = zenoh.as_ref().map(|z| z.0.clone());
        let mut lanes = Vec::new();
        let deps = RigDeps {
            rt_priority: config.rt_priority,
            heartbeat_ms: config.heartbeat_ms,
            limits: config.limits,
            sink: store.sink(),
            live: live.clone(),
        };
        let mut rigs = HashMap::new();
        for rc in &config.rigs {
            let lane = feed.as_ref().map(|f| {
                let l = Lane::new(&rc.id, live.counters.clone(), config.zenoh_private());
                lanes.push(l.clone());
                (l, f.clone())
            });
            let tx = live.start_hub(&rc.id, lane);
            let camera = rc.camera.clone().map(|c| crate::live::camera::Camera::start(&rc.id, c, live.clone()));
            let rig = Rig::start(rc, deps.clone(), tx, camera)
                .map_err(|source| StartError::Rig { rig: rc.id.clone(), source })?;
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
        // Live sessions close when their credential stops holding.
        tokio::spawn(crate::live::guard::watch(accounts.clone(), live.guards.clone()));
        let bookings = Bookings::new(store.clone());
        let leases = Leases::open(bookings.clone(), config.bookings.clone(), &ids)
            .await
            .map_err(|e| StartError::Jobs(e.to_string()))?;
        let remote_keys = Arc::new(crate::auth::jwt::RemoteKeys::default());
        let lti = Arc::new(crate::lti::Lti::new(store.clone(), remote_keys.clone()));
        let classes =
            crate::classes::Classes::new(store.clone(), accounts.clone(), lti.clone(), config.public_url.clone());
        let sso = config
            .sso
            .clone()
            .map(|c| Arc::new(crate::auth::sso::Sso::new(c.clone(), c.client_secret.clone(), remote_keys.clone())));
        let jobs =
            Jobs::new(store, rigs, (config.workers, config.batch_nice), live.clone(), Arc::new(leases), config.quotas);
        jobs.set_camera_record(config.camera_record);
        // Runs made for an assignment are scored as they end.
        let (ended_tx, ended_rx) = tokio::sync::mpsc::unbounded_channel();
        jobs.on_end(ended_tx);
        tokio::spawn(classes.clone().grader(ended_rx));
        jobs.start().await.map_err(|e| StartError::Jobs(e.to_string()))?;
        let f = &config.fleet;
        let fleet = crate::fleet::Fleet::new(
            f.enabled,
            f.name.clone(),
            f.credential.clone(),
            Keys::new(&config.zenoh_prefix),
            ids,
        );
        let minute = std::time::Duration::from_secs(60);
        let state = Self {
            sign_ins: Arc::new(crate::auth::throttle::RateLimit::new(SIGN_INS_PER_MINUTE, minute)),
            refusals: Arc::new(crate::auth::throttle::RateLimit::new(REFUSALS_AUDITED_PER_MINUTE, minute)),
            classes,
            lti,
            sso,
            fleet,
            jobs,
            config: Arc::new(config),
            live,
            zenoh: Arc::new(tokio::sync::Mutex::new(None)),
            zenoh_task: Arc::new(std::sync::Mutex::new(None)),
            closing: Arc::new(AtomicBool::new(false)),
            lanes: Arc::new(lanes),
            accounts,
            logins: Arc::default(),
            estops: Arc::new(crate::auth::throttle::RateLimit::new(
                ESTOPS_PER_MINUTE,
                std::time::Duration::from_secs(60),
            )),
            first_login: first_login.map(Arc::new),
            health_probe: Arc::default(),
            capabilities,
        };
        if let Some((_, rx)) = zenoh {
            match &state.config.zenoh {
                // Our own listener: a failure is a configuration error, said at once.
                ZenohMode::Listen(_) => {
                    let session = zio::open_session(&state.config.zenoh, &state.config.zenoh_security)
                        .await
                        .map_err(StartError::Zenoh)?;
                    state.serve_zenoh(session, rx).await.map_err(StartError::Zenoh)?;
                }
                // A router may start after us, or restart: the rig and the HTTP API do not
                // wait for it; Zenoh comes up when the router answers.
                ZenohMode::Connect(_) => {
                    let st = state.clone();
                    let task = tokio::spawn(async move {
                        let session = match zio::open_session(&st.config.zenoh, &st.config.zenoh_security).await {
                            Ok(s) => s,
                            Err(e) => return tracing::error!(error = %e, "zenoh is off"),
                        };
                        if let Err(e) = st.serve_zenoh(session, rx).await {
                            tracing::error!(error = %e, "zenoh is off");
                        }
                    });
                    *state.zenoh_task.lock().expect("zenoh task lock") = Some(task);
                }
                ZenohMode::Off => {}
            }
        }
        Ok(state)
    }

    async fn serve_zenoh(
        &self,
        session: zenoh::Session,
        mut feed: tokio::sync::mpsc::Receiver<BurstMessage>,
    ) -> Result<(), zenoh::Error> {
        // What queued while there was no session is stale: live means now.
        while let Ok((lane, _, last)) = feed.try_recv() {
            if last {
                lane.batch_done();
            }
        }
        let keys = Keys::new(&self.config.zenoh_prefix);
        let lanes = self.lanes.to_vec();
        let session_of_fleet = session.clone();
        let rigs: Vec<String> = self.jobs.rigs().keys().cloned().collect();
        crate::queryable::serve(
            &session,
            &keys,
            self.jobs.clone(),
            self.live.counters.clone(),
            self.accounts.clone(),
            self.capabilities.clone(),
        )
        .await?;
        let private = self.config.zenoh_private();
        if private {
            tracing::info!("zenoh: experiments' telemetry and events are not published (zenoh_telemetry = \"idle\")");
        }
        let io = ZenohIo::serve(session, feed, keys, &rigs, self.live.clone(), lanes, private).await?;
        tracing::info!("zenoh session up");
        *self.zenoh.lock().await = Some(io);
        self.fleet.attach(session_of_fleet).await?;
        Ok(())
    }

    /// Routers and peers of the Zenoh session, if it is up.
    pub async fn zenoh_links(&self) -> Option<(usize, usize)> {
        match self.zenoh.lock().await.as_ref() {
            Some(z) => Some(z.links().await),
            None => None,
        }
    }

    /// Users, tokens, sessions, the audit log.
    pub fn accounts(&self) -> &Accounts {
        &self.accounts
    }

    /// On a first start (no users yet): the admin password generated (None if it came from
    /// `RIG_GATEWAY_ADMIN_PASSWORD`) and the one-time login code, to be shown once.
    pub fn first_login(&self) -> Option<(Option<String>, String)> {
        self.first_login.as_deref().cloned()
    }

    /// The gateway has begun to shut down.
    pub fn closing(&self) -> bool {
        self.closing.load(Ordering::Acquire)
    }

    /// First step of a shutdown, before HTTP drains: stop taking jobs, put every running
    /// experiment into its safe stop and record it aborted, and answer long-polls.
    pub async fn stop_rigs(&self) {
        self.closing.store(true, Ordering::Release);
        self.jobs.shutdown().await;
    }

    /// Second step, once HTTP has drained: close viewers and Zenoh, stop the loops, flush.
    pub async fn shutdown(&self) {
        self.stop_rigs().await;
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
        if let Err(e) = self.jobs.store().checkpoint().await {
            tracing::warn!(error = %e, "the WAL could not be checkpointed at stop (it is replayed at the next start)");
        }
    }
}
