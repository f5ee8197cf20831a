//! The gateway's Zenoh side: one session, publishing telemetry, rig status and experiment
//! events, and a liveliness token per rig while it is online. (The queryable that serves
//! stored records over the same session is `crate::queryable`, above the jobs it reads.)
//!
//! Zenoh itself is not authenticated here (peers on loopback, or a router you secure), so
//! what it publishes reaches every peer of the network. See TELEMETRY.md.
//!
//! Peer mode listening on `tcp/127.0.0.1:7447` by default, or client mode connecting to a
//! `zenohd` router. Multicast scouting is always off: endpoints are explicit.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use tokio::sync::mpsc;
use zenoh::qos::CongestionControl;

use super::hub::{BurstMessage, Live, ZenohFeed};
use super::keys::Keys;
use super::lane::Lane;
use crate::config::{ZenohMode, ZenohSecurity};

/// Telemetry messages larger than this come from a burst (paced ones carry 1-2 samples).
const BURST_BYTES: usize = 64 * 1024;
/// Pause after each burst message (~300 kB): caps a burst at ~150 MB/s, ~500 k samples/s.
const BURST_PAUSE_US: u64 = 2000;

/// Builds the session configuration (multicast scouting off, explicit endpoints), with the
/// credentials of a secured network.
pub fn config(mode: &ZenohMode, sec: &ZenohSecurity) -> zenoh::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    c.insert_json5("scouting/multicast/enabled", "false")?;
    let js = |v: &str| serde_json::to_string(v).unwrap_or_default();
    let path = |p: &std::path::Path| js(&p.to_string_lossy());
    if let (Some(u), Some(p)) = (&sec.user, &sec.password) {
        c.insert_json5("transport/auth/usrpwd/user", &js(u))?;
        c.insert_json5("transport/auth/usrpwd/password", &js(p))?;
    }
    if let Some(ca) = &sec.root_ca {
        c.insert_json5("transport/link/tls/root_ca_certificate", &path(ca))?;
    }
    if let (Some(cert), Some(key)) = (&sec.certificate, &sec.private_key) {
        match mode {
            ZenohMode::Connect(_) => {
                c.insert_json5("transport/link/tls/connect_certificate", &path(cert))?;
                c.insert_json5("transport/link/tls/connect_private_key", &path(key))?;
                c.insert_json5("transport/link/tls/enable_mtls", "true")?;
            }
            _ => {
                c.insert_json5("transport/link/tls/listen_certificate", &path(cert))?;
                c.insert_json5("transport/link/tls/listen_private_key", &path(key))?;
            }
        }
    }
    match mode {
        ZenohMode::Listen(eps) => {
            c.insert_json5("mode", "\"peer\"")?;
            c.insert_json5("listen/endpoints", &serde_json::to_string(eps).unwrap_or_default())?;
        }
        ZenohMode::Connect(eps) => {
            c.insert_json5("mode", "\"client\"")?;
            c.insert_json5("connect/endpoints", &serde_json::to_string(eps).unwrap_or_default())?;
            c.insert_json5("listen/endpoints", "[]")?;
            // Wait for the router however long it takes (retrying 1 s, 2 s, 4 s, 4 s ...)
            // instead of failing: the gateway opens its session in the background.
            c.insert_json5("connect/timeout_ms", "-1")?;
            c.insert_json5("connect/exit_on_failure", "false")?;
        }
        ZenohMode::Off => {}
    }
    Ok(c)
}

/// The running Zenoh side.
pub struct ZenohIo {
    session: zenoh::Session,
    tokens: Vec<zenoh::liveliness::LivelinessToken>,
    lanes: Vec<Arc<Lane>>,
}

impl std::fmt::Debug for ZenohIo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohIo").finish_non_exhaustive()
    }
}

/// The burst feed from the hubs to the Zenoh publisher task (bounded: a full feed drops).
pub fn feed() -> (ZenohFeed, mpsc::Receiver<BurstMessage>) {
    mpsc::channel(1024)
}

/// Opens the session. In client mode this waits until the router answers (see [`config`]).
pub async fn open_session(mode: &ZenohMode, sec: &ZenohSecurity) -> Result<zenoh::Session, zenoh::Error> {
    zenoh::open(config(mode, sec)?).await
}

impl ZenohIo {
    /// Routers and peers this session is connected to now.
    pub async fn links(&self) -> (usize, usize) {
        let info = self.session.info();
        (info.routers_zid().await.count(), info.peers_zid().await.count())
    }

    /// Declares publishers (installed in each rig's lane), tokens and queryables, and starts
    /// their tasks.
    pub async fn serve(
        session: zenoh::Session,
        mut feed: mpsc::Receiver<BurstMessage>,
        keys: Keys,
        rigs: &[String],
        live: Arc<Live>,
        lanes: Vec<Arc<Lane>>,
        private: bool,
    ) -> Result<Self, zenoh::Error> {
        let mut tokens = Vec::new();
        for rig in rigs {
            tokens.push(session.liveliness().declare_token(keys.alive(rig)).await?);
        }
        for lane in &lanes {
            let p = session
                .declare_publisher(keys.telemetry(lane.rig()))
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .await?;
            // Whether anyone subscribes: the hub encodes for Zenoh, and the idle loop rings
            // every tick, only while someone does (`Live::watched`).
            let l = live.clone();
            let rig = lane.rig().to_string();
            p.matching_listener()
                .callback(move |m| {
                    if let Some(s) = l.rigs.get(&rig) {
                        s.zenoh_watched.store(m.matching(), Ordering::Relaxed);
                    }
                })
                .background()
                .await?;
            lane.install(Some(p));
        }
        // Telemetry bursts (paced telemetry is published by the hubs, through the lanes).
        tokio::spawn(async move {
            while let Some((lane, payload, last)) = feed.recv().await {
                let big = payload.len() > BURST_BYTES;
                lane.publish(payload);
                if last {
                    lane.batch_done();
                }
                if big {
                    // A burst (an unpaced run): let the transmission queue drain between
                    // large messages, so that Drop discards only for a stalled peer. The
                    // feed in front of this task absorbs the wait (or counts its drops).
                    tokio::time::sleep(std::time::Duration::from_micros(BURST_PAUSE_US)).await;
                }
            }
        });
        // Events and rig status.
        let (s2, k2, mut events, counters) =
            (session.clone(), keys.clone(), live.events.subscribe(), live.counters.clone());
        tokio::spawn(async move {
            loop {
                match events.recv().await {
                    Ok(e) => {
                        // Private: an experiment's events stay off the network; a rig's
                        // state goes out without the experiment it names.
                        let (key, json) = match (e.experiment, private) {
                            (Some(_), true) => match &e.redacted {
                                Some(r) => (k2.status(&e.rig), r.as_str().to_string()),
                                None => continue,
                            },
                            // A rig's state goes on its status key, whichever run it names.
                            (Some(_), false) if e.frame.event == "rig-state" => {
                                (k2.status(&e.rig), e.json.as_str().to_string())
                            }
                            (Some(id), false) => (k2.events(&e.rig, id), e.json.as_str().to_string()),
                            (None, _) => (k2.status(&e.rig), e.json.as_str().to_string()),
                        };
                        if s2.put(key, json).congestion_control(CongestionControl::Block).await.is_ok() {
                            counters.zenoh_publications.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        counters.zenoh_dropped.fetch_add(n, Ordering::Relaxed);
                    }
                    Err(_) => break,
                }
            }
        });
        Ok(Self { session, tokens, lanes })
    }

    /// Withdraws the publishers and liveliness tokens and closes the session.
    pub async fn close(self) {
        for lane in &self.lanes {
            if let Some(p) = lane.install(None) {
                let _ = p.undeclare().await;
            }
        }
        for t in self.tokens {
            let _ = t.undeclare().await;
        }
        let _ = self.session.close().await;
    }
}
