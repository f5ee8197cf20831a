//! The gateway as an LTI 1.3 tool (LTI Advantage): an LMS (Moodle, Canvas, Blackboard) that an
//! admin registered ([`platforms`]) launches it from a course, by the OpenID Connect
//! third-party-initiated login ([`launch`]: state and nonce, the id_token checked against the
//! platform's published keys, its audience, times, deployment and nonce, each used once);
//! the tool answers a Deep Linking request with an assignment signed by its own key
//! ([`keys`]), and calls the platform's services with a token it gets by a signed client
//! assertion ([`services`]: the roster by Names and Role Provisioning, scores by Assignment
//! and Grade Services). What a launch means here (the user, the course, the assignment) is
//! decided by `classes` and `http/lti.rs`; this room speaks the protocol alone.

pub mod keys;
pub mod launch;
pub mod platforms;
pub mod services;

use std::sync::Arc;

use crate::auth::jwt::RemoteKeys;
use crate::store::Store;

pub use launch::LoginRequest;
pub use platforms::Platform;

/// The LTI claims' names.
pub mod claim {
    pub const MESSAGE_TYPE: &str = "https://purl.imsglobal.org/spec/lti/claim/message_type";
    pub const VERSION: &str = "https://purl.imsglobal.org/spec/lti/claim/version";
    pub const DEPLOYMENT_ID: &str = "https://purl.imsglobal.org/spec/lti/claim/deployment_id";
    pub const ROLES: &str = "https://purl.imsglobal.org/spec/lti/claim/roles";
    pub const CONTEXT: &str = "https://purl.imsglobal.org/spec/lti/claim/context";
    pub const CUSTOM: &str = "https://purl.imsglobal.org/spec/lti/claim/custom";
    pub const DEEP_LINKING: &str = "https://purl.imsglobal.org/spec/lti-dl/claim/deep_linking_settings";
    pub const DL_CONTENT_ITEMS: &str = "https://purl.imsglobal.org/spec/lti-dl/claim/content_items";
    pub const DL_DATA: &str = "https://purl.imsglobal.org/spec/lti-dl/claim/data";
    pub const NRPS: &str = "https://purl.imsglobal.org/spec/lti-nrps/claim/namesroleservice";
    pub const AGS: &str = "https://purl.imsglobal.org/spec/lti-ags/claim/endpoint";
}

/// The OAuth 2 scopes of the services.
pub mod scope {
    pub const NRPS: &str = "https://purl.imsglobal.org/spec/lti-nrps/scope/contextmembership.readonly";
    pub const SCORE: &str = "https://purl.imsglobal.org/spec/lti-ags/scope/score";
}

#[derive(Debug, thiserror::Error)]
pub enum LtiError {
    /// A launch or login that does not check out (401): the text names the check.
    #[error("{0}")]
    Refused(String),
    /// Unknown platform, client or deployment (403): not an LMS this gateway trusts.
    #[error("{0}")]
    Unknown(String),
    /// A field of a registration is wrong (422).
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    /// The platform's service failed or refused (502).
    #[error("the LMS: {0}")]
    Platform(String),
    #[error("{0}")]
    Internal(String),
}

impl From<sqlx::Error> for LtiError {
    fn from(e: sqlx::Error) -> Self {
        Self::Internal(e.to_string())
    }
}

impl From<crate::store::StoreError> for LtiError {
    fn from(e: crate::store::StoreError) -> Self {
        Self::Internal(e.to_string())
    }
}

/// The tool: its key, the platforms' keys, the logins in flight.
#[derive(Debug)]
pub struct Lti {
    pub(crate) store: Store,
    key: tokio::sync::OnceCell<keys::ToolKey>,
    pub(crate) remote: Arc<RemoteKeys>,
    pub(crate) http: reqwest::Client,
    pub(crate) pending: launch::PendingLogins,
    /// Deep-linking requests waiting for the instructor's choice.
    pub(crate) deep_links: launch::PendingDeepLinks,
    /// Service tokens by (platform, scope), until shortly before they expire.
    pub(crate) tokens: tokio::sync::Mutex<std::collections::HashMap<(i64, String), (String, std::time::Instant)>>,
}

impl Lti {
    pub fn new(store: Store, remote: Arc<RemoteKeys>) -> Self {
        Self {
            store,
            key: tokio::sync::OnceCell::new(),
            remote,
            http: crate::auth::jwt::outbound_client(),
            pending: Default::default(),
            deep_links: Default::default(),
            tokens: Default::default(),
        }
    }

    /// The tool's key (made at the first use).
    pub async fn key(&self) -> Result<&keys::ToolKey, LtiError> {
        self.key.get_or_try_init(|| keys::ToolKey::load_or_make(&self.store)).await
    }
}
