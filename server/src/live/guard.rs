//! Live sessions outlive no right to them. A WebSocket or Foxglove session is authenticated
//! once, at its upgrade; it then streams for hours. Each session therefore registers the
//! credential it came with here, and one task ([`watch`]) re-checks them: every
//! [`POLL`] it reads the accounts' revision (revoked tokens, disabled users, sessions:
//! what `rig-gateway token revoke`, `user disable` and a logout change, also from another
//! process), and on a change, or every [`FULL`] regardless (expiry), authenticates every
//! registered credential again. A session whose credential no longer holds is told why and
//! closed (WebSocket close 1008, the reason in the close frame). Shares are not here: an
//! experiment's live audience (`hub.rs`) is looked up for each frame, so an unshare holds
//! from the next frame.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::auth::{Accounts, AuthError};

/// How often the accounts' revision is read.
pub const POLL: Duration = Duration::from_millis(250);
/// Every credential is checked again at least this often (tokens expire).
pub const FULL: Duration = Duration::from_secs(30);

/// The credential a session was opened with, held in memory for the session's life only.
#[derive(Clone, PartialEq, Eq)]
pub enum Credential {
    Token(String),
    Cookie(String),
}

impl std::fmt::Debug for Credential {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Token(_) => "Token(..)",
            Self::Cookie(_) => "Cookie(..)",
        })
    }
}

/// The open sessions' credentials.
#[derive(Debug, Default)]
pub struct Guards {
    next: AtomicU64,
    sessions: Mutex<HashMap<u64, Registered>>,
}

/// A session's credential and where to tell it that it no longer holds.
type Registered = (Credential, tokio::sync::watch::Sender<Option<String>>);

/// One session's registration; `revoked` turns Some(reason) when its credential stops
/// holding. Dropped with the session.
#[derive(Debug)]
pub struct Guard {
    id: u64,
    of: Arc<Guards>,
    pub revoked: tokio::sync::watch::Receiver<Option<String>>,
}

impl Drop for Guard {
    fn drop(&mut self) {
        self.of.sessions.lock().expect("guards lock").remove(&self.id);
    }
}

impl Guards {
    /// Registers a session opened with `c` (None: a session without a credential, in unit
    /// tests; it is never revoked).
    pub fn enter(self: &Arc<Self>, c: Option<Credential>) -> Guard {
        let (tx, rx) = tokio::sync::watch::channel(None);
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        if let Some(c) = c {
            self.sessions.lock().expect("guards lock").insert(id, (c, tx));
        }
        Guard { id, of: self.clone(), revoked: rx }
    }

    fn snapshot(&self) -> Vec<(u64, Credential)> {
        self.sessions.lock().expect("guards lock").iter().map(|(id, (c, _))| (*id, c.clone())).collect()
    }

    fn revoke(&self, id: u64, reason: String) {
        if let Some((_, tx)) = self.sessions.lock().expect("guards lock").remove(&id) {
            let _ = tx.send(Some(reason));
        }
    }

    /// Sessions registered now.
    pub fn len(&self) -> usize {
        self.sessions.lock().expect("guards lock").len()
    }
}

/// Re-checks the registered credentials for the gateway's life (see the module doc).
pub async fn watch(accounts: Accounts, guards: Arc<Guards>) {
    let mut seen: Option<String> = None;
    let mut last_full = tokio::time::Instant::now();
    let mut tick = tokio::time::interval(POLL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        if guards.len() == 0 {
            continue;
        }
        let rev = match accounts.revision().await {
            Ok(r) => Some(r),
            Err(e) => {
                tracing::debug!(error = %e, "accounts revision unreadable; sessions re-checked later");
                continue;
            }
        };
        if rev == seen && last_full.elapsed() < FULL {
            continue;
        }
        seen = rev;
        last_full = tokio::time::Instant::now();
        for (id, c) in guards.snapshot() {
            let r = match &c {
                Credential::Token(t) => accounts.authenticate_token(t).await.map(|_| ()),
                Credential::Cookie(k) => accounts.authenticate_session(k).await.map(|_| ()),
            };
            match r {
                Ok(()) => {}
                // A storage fault is no verdict on the credential: try again later.
                Err(AuthError::Db(_) | AuthError::Store(_) | AuthError::Busy) => {}
                Err(e) => guards.revoke(id, e.to_string()),
            }
        }
    }
}
