//! A fleet of gateways on one Zenoh network (a `zenohd` router): each keeps its own rigs,
//! store and HTTP API; a gateway started with `--fleet` also lists every other rig of the
//! network and forwards requests for them to the gateway that owns them.
//!
//! * Discovery: each rig's liveliness token (`lab/rigs/{rig}/alive`) says it is online; its
//!   descriptor (`lab/rigs/{rig}/info`, a queryable every gateway answers) says which
//!   gateway owns it and how it is set up; its status key (`lab/rigs/{rig}/status`) keeps
//!   its state current. A rig whose token goes is kept, marked offline.
//! * Forwarding: a submission or a record read for a remote rig goes to the owner as a
//!   Zenoh query on the owner's `lab/rigs/{rig}/forward` (the operation in the envelope) carrying a
//!   [`envelope`]: the caller's identity, signed with the fleet credential. The owner checks
//!   it (the signature, its age, its nonce) and applies its own rules to that caller (the
//!   route is `http/fleet.rs`); its answer (status and body) is relayed as it is.
//! * Ids: a remote experiment is `{rig}:{id}` (`arm2:17`) through the fleet gateway, which
//!   no local id can be.

pub mod envelope;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use zenoh::sample::SampleKind;

use crate::auth::Principal;
use crate::live::keys::Keys;

/// How long a forwarded request may take before the fleet gateway gives up.
pub const FORWARD_TIMEOUT: Duration = Duration::from_secs(15);

/// The longest long-poll (`wait`) a forwarded read or submission waits at the owner: well
/// inside [`FORWARD_TIMEOUT`], so that the owner's answer (the record as it is then) comes
/// back rather than a timeout. A client that asked for longer asks again.
pub const FORWARDED_WAIT_MAX_S: f64 = 10.0;

/// A rig as its gateway describes it to the fleet (public: no user names).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Descriptor {
    pub id: String,
    /// The owning gateway's fleet name.
    pub gateway: String,
    /// "sim" or "hardware".
    pub backend: String,
    pub pacing: String,
    pub mounted_payload_kg: f64,
    pub state: String,
}

/// A rig of another gateway, as this one knows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RemoteRig {
    #[serde(flatten)]
    pub rig: Descriptor,
    pub online: bool,
    /// When it was last seen to change (RFC 3339).
    pub since: String,
}

/// Why a forwarded request could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    #[error("no rig {0:?} on this gateway or in the fleet")]
    Unknown(String),
    #[error("rig {0:?} is offline: its gateway left the fleet")]
    Offline(String),
    #[error("the fleet is not up: no Zenoh session yet (is the router reachable?)")]
    NoSession,
    #[error("this gateway has no fleet credential ([fleet] credential): it cannot forward")]
    NoCredential,
    #[error("rig {rig:?}'s gateway did not answer within {secs} s")]
    Timeout { rig: String, secs: u64 },
    #[error("rig {rig:?}'s gateway answered what this gateway cannot read: {detail}")]
    Garbled { rig: String, detail: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// The owner's answer to a forwarded request: an HTTP status and body, relayed as they are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Answer {
    pub status: u16,
    pub body: serde_json::Value,
}

/// This gateway's part in the fleet.
#[derive(Debug)]
pub struct Fleet {
    /// `--fleet`: list the fleet's rigs and forward to them.
    pub enabled: bool,
    /// This gateway's name in the fleet.
    pub name: String,
    pub(crate) credential: Option<Vec<u8>>,
    pub verifier: envelope::Verifier,
    pub keys: Keys,
    session: tokio::sync::watch::Sender<Option<zenoh::Session>>,
    remote: Mutex<Seen>,
    local: Vec<String>,
}

/// What this gateway has seen of the others, under one lock: the rigs described so far and
/// the rigs whose liveliness token is up now. A descriptor may arrive after its gateway's
/// token went away (the query was answered just before a kill): it is then recorded
/// offline, so the token alone says online.
#[derive(Debug, Default)]
struct Seen {
    rigs: BTreeMap<String, RemoteRig>,
    alive: std::collections::BTreeSet<String>,
}

impl Fleet {
    pub fn new(enabled: bool, name: String, credential: Option<String>, keys: Keys, local: Vec<String>) -> Arc<Self> {
        let credential = credential.map(String::into_bytes);
        Arc::new(Self {
            enabled,
            name,
            verifier: envelope::Verifier::new(credential.clone()),
            credential,
            keys,
            session: tokio::sync::watch::channel(None).0,
            remote: Mutex::new(Seen::default()),
            local,
        })
    }

    /// The Zenoh session, once it is up.
    pub async fn session(&self) -> zenoh::Session {
        let mut rx = self.session.subscribe();
        loop {
            if let Some(s) = rx.borrow_and_update().clone() {
                return s;
            }
            if rx.changed().await.is_err() {
                std::future::pending::<()>().await;
            }
        }
    }

    /// The session is up: start discovering the fleet's rigs (with `--fleet`). Without a
    /// credential nothing the network says can be told from a forgery: no rig is listed.
    pub async fn attach(self: &Arc<Self>, session: zenoh::Session) -> Result<(), zenoh::Error> {
        self.session.send_replace(Some(session.clone()));
        if !self.enabled {
            return Ok(());
        }
        if self.credential.is_none() {
            tracing::warn!(
                "fleet: no [fleet] credential: this gateway lists no other gateway's rigs and forwards nothing \
                 (requests for them are answered 503); give every gateway of the fleet the same credential"
            );
            return Ok(());
        }
        let alive = session.liveliness().declare_subscriber(self.keys.all_alive()).history(true).await?;
        let me = self.clone();
        let s2 = session.clone();
        tokio::spawn(async move {
            while let Ok(sample) = alive.recv_async().await {
                let Some(rig) = me.keys.rig_of(sample.key_expr().as_str()) else { continue };
                if me.local.contains(&rig) {
                    continue;
                }
                match sample.kind() {
                    SampleKind::Put => {
                        // Known: online again at once; the descriptor refreshes it.
                        me.set_online(&rig, true);
                        let (me, s) = (me.clone(), s2.clone());
                        tokio::spawn(async move { me.describe(&s, &rig).await });
                    }
                    SampleKind::Delete => me.set_online(&rig, false),
                }
            }
        });
        let status = session.declare_subscriber(self.keys.all_status()).await?;
        let me = self.clone();
        tokio::spawn(async move {
            while let Ok(sample) = status.recv_async().await {
                let Some(rig) = me.keys.rig_of(sample.key_expr().as_str()) else { continue };
                let Ok(v) = serde_json::from_slice::<serde_json::Value>(&sample.payload().to_bytes()) else { continue };
                if v["event"] == "rig-state" {
                    if let (Some(st), Some(r)) =
                        (v["status"].as_str(), me.remote.lock().expect("fleet").rigs.get_mut(&rig))
                    {
                        // A status sent just before the gateway went away does not revive it.
                        if r.online {
                            r.rig.state = st.to_string();
                        }
                    }
                }
            }
        });
        Ok(())
    }

    /// Asks `rig`'s gateway for its descriptor and records it online. A gateway declares
    /// its rig's token as its session comes up, its descriptor a moment later: ask again
    /// (100 ms, 200 ms ... 2 s apart, for about a minute) until it answers.
    async fn describe(&self, session: &zenoh::Session, rig: &str) {
        let mut pause = Duration::from_millis(100);
        for _ in 0..40 {
            if let Ok(replies) = session.get(self.keys.info(rig)).timeout(Duration::from_secs(2)).await {
                while let Ok(reply) = replies.recv_async().await {
                    let Ok(sample) = reply.result() else { continue };
                    let bytes = sample.payload().to_bytes();
                    // Only a gateway of this fleet can sign a descriptor: a rogue's is ignored.
                    let mac = sample.attachment().map(|a| a.to_bytes().to_vec()).unwrap_or_default();
                    let Some(cred) = self.credential.as_deref() else { return };
                    if !envelope::mac_matches(&mac, &envelope::descriptor_mac(cred, rig, &bytes)) {
                        tracing::warn!(rig, "fleet: a descriptor without this fleet's signature was ignored");
                        continue;
                    }
                    let Ok(d) = serde_json::from_slice::<Descriptor>(&bytes) else { continue };
                    if d.id != rig {
                        continue;
                    }
                    self.record(d);
                    return;
                }
            }
            tokio::time::sleep(pause).await;
            pause = (pause * 2).min(Duration::from_secs(2));
        }
        tracing::warn!(rig, "fleet: the rig's gateway never answered for its descriptor");
    }

    /// Records a rig's descriptor: online if its token is up now, else offline.
    fn record(&self, d: Descriptor) {
        let mut seen = self.remote.lock().expect("fleet");
        let online = seen.alive.contains(&d.id);
        let mut r = RemoteRig { rig: d, online, since: crate::time::now_rfc3339() };
        if !online {
            r.rig.state = "offline".into();
        }
        seen.rigs.insert(r.rig.id.clone(), r);
    }

    fn set_online(&self, rig: &str, online: bool) {
        let mut seen = self.remote.lock().expect("fleet");
        if online {
            seen.alive.insert(rig.to_string());
        } else {
            seen.alive.remove(rig);
        }
        if let Some(r) = seen.rigs.get_mut(rig) {
            if r.online != online {
                r.online = online;
                r.since = crate::time::now_rfc3339();
                if !online {
                    r.rig.state = "offline".into();
                }
            }
        }
    }

    /// The other gateways' rigs seen so far, by id.
    pub fn remote_rigs(&self) -> Vec<RemoteRig> {
        self.remote.lock().expect("fleet").rigs.values().cloned().collect()
    }

    /// Whether `rig` is another gateway's (known to this one).
    pub fn is_remote(&self, rig: &str) -> bool {
        // Without a credential no rig is ever listed: say why (503) rather than "no such rig".
        self.enabled && (self.credential.is_none() || self.remote.lock().expect("fleet").rigs.contains_key(rig))
    }

    /// Forwards `op` with `body` for `caller` to `rig`'s gateway at `key`; its answer.
    pub async fn forward(
        &self,
        caller: &Principal,
        rig: &str,
        key: String,
        op: &str,
        body: serde_json::Value,
    ) -> Result<Answer, FleetError> {
        let cred = self.credential.as_deref().ok_or(FleetError::NoCredential)?;
        let owner = self.remote.lock().expect("fleet").rigs.get(rig).map(|r| (r.online, r.rig.gateway.clone()));
        let gateway = match owner {
            None => return Err(FleetError::Unknown(rig.into())),
            Some((false, _)) => return Err(FleetError::Offline(rig.into())),
            Some((true, g)) => g,
        };
        let session = self.session.borrow().clone().ok_or(FleetError::NoSession)?;
        let who = envelope::Vouched { name: caller.name.clone(), role: caller.role, via: self.name.clone() };
        let to = envelope::Destination { gateway, rig: rig.into() };
        let env = envelope::envelope(who, to, op, body);
        let nonce = env.nonce.clone();
        let bytes = envelope::seal(cred, env);
        let replies = session
            .get(key)
            .payload(bytes)
            .timeout(FORWARD_TIMEOUT)
            .await
            .map_err(|e| FleetError::Zenoh(e.to_string()))?;
        let timeout = || FleetError::Timeout { rig: rig.into(), secs: FORWARD_TIMEOUT.as_secs() };
        // The first answer signed for this request: another participant's are not believed.
        loop {
            let reply = replies.recv_async().await.map_err(|_| timeout())?;
            let Ok(s) = reply.result() else { continue };
            let bytes = s.payload().to_bytes().to_vec();
            let mac = s.attachment().map(|a| a.to_bytes().to_vec()).unwrap_or_default();
            if !envelope::mac_matches(&mac, &envelope::answer_mac(cred, &nonce, &bytes)) {
                tracing::warn!(rig, "fleet: an answer without this fleet's signature was ignored");
                continue;
            }
            return serde_json::from_slice(&bytes).map_err(|e| FleetError::Garbled {
                rig: rig.into(),
                detail: format!("{e}: {}", String::from_utf8_lossy(&bytes)),
            });
        }
    }
}

/// A fleet id `{rig}:{id}`: (rig, id).
pub fn parse_id(s: &str) -> Option<(&str, i64)> {
    let (rig, id) = s.split_once(':')?;
    let id = id.parse().ok().filter(|v: &i64| *v > 0)?;
    (!rig.is_empty()).then_some((rig, id))
}

#[cfg(test)]
mod tests {
    #[test]
    fn fleet_ids_name_the_rig_and_the_owner_s_id() {
        assert_eq!(super::parse_id("arm2:17"), Some(("arm2", 17)));
        assert_eq!(super::parse_id("17"), None);
        assert_eq!(super::parse_id(":17"), None);
        assert_eq!(super::parse_id("arm2:x"), None);
        assert_eq!(super::parse_id("arm2:0"), None);
    }

    fn descriptor(id: &str) -> super::Descriptor {
        super::Descriptor {
            id: id.into(),
            gateway: "gw-c".into(),
            backend: "sim".into(),
            pacing: "realtime".into(),
            mounted_payload_kg: 0.0,
            state: "idle".into(),
        }
    }

    /// The race the fleet test met in CI (2026-12-23): the descriptor query was answered just
    /// before the gateway was killed, and recorded after its token's Delete. The token alone
    /// says online, so the rig stays offline.
    #[test]
    fn a_descriptor_that_lands_after_the_token_went_away_is_offline() {
        let f = super::Fleet::new(true, "gw-a".into(), Some("k".into()), crate::live::keys::Keys::new("lab"), vec![]);
        f.set_online("armC", true);
        f.set_online("armC", false);
        f.record(descriptor("armC"));
        let r = &f.remote_rigs()[0];
        assert!(!r.online);
        assert_eq!(r.rig.state, "offline");
        // Token up again: the descriptor that follows records it online with its state.
        f.set_online("armC", true);
        f.record(descriptor("armC"));
        let r = &f.remote_rigs()[0];
        assert!(r.online);
        assert_eq!(r.rig.state, "idle");
    }
}
