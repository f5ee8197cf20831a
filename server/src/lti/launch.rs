//! The launch: the platform's third-party-initiated login (it names itself, the user and the
//! link), the tool's authentication request back to it (a fresh state and nonce), and the
//! id_token the platform posts to the launch URL, checked before anything is believed:
//! signature by the platform's published key, issuer, audience (our client id), times,
//! nonce (ours, and never seen before), deployment (one the admin registered), LTI version
//! and message type. The state is used once and is young; behind TLS it must also come back
//! in the browser that began the login (a cookie), so a launch cannot be planted in another
//! browser.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use serde::Deserialize;
use serde_json::Value;

use super::{claim, Lti, LtiError, Platform};
use crate::auth::jwt::{now_s, Expect, JwtError, LEEWAY_S};
use crate::auth::secret::{random_hex, same, sha256};
use crate::auth::sso::make_room;
use crate::auth::Role;

/// A login must come back as a launch within this time.
pub const LOGIN_FOR: Duration = Duration::from_secs(600);
/// A deep-linking choice must be made within this time of its launch.
pub const DEEP_LINK_FOR: Duration = Duration::from_secs(3600);
/// Logins (and deep links) in flight kept at most; the oldest go first.
pub const MAX_PENDING: usize = 10_000;

/// The platform's login initiation (query or form of `/api/v1/lti/login`).
#[derive(Debug, Clone, Deserialize, utoipa::IntoParams, utoipa::ToSchema)]
#[into_params(parameter_in = Query)]
pub struct LoginRequest {
    /// The platform's issuer.
    pub iss: String,
    /// The platform's opaque id of the user, echoed back.
    pub login_hint: String,
    /// Where the launch should land (the tool's launch URL).
    pub target_link_uri: String,
    pub lti_message_hint: Option<String>,
    pub client_id: Option<String>,
    pub lti_deployment_id: Option<String>,
}

#[derive(Debug)]
pub(crate) struct Login {
    platform: i64,
    nonce: String,
    binding: Vec<u8>,
    at: Instant,
}

#[derive(Debug, Default)]
pub(crate) struct PendingLogins(std::sync::Mutex<HashMap<String, Login>>);

/// What a Deep Linking request asks for, kept until the instructor chooses.
#[derive(Debug, Clone)]
pub struct DeepLinkSettings {
    pub return_url: String,
    pub data: Option<Value>,
    pub accept_types: Vec<String>,
}

#[derive(Debug, Clone)]
pub struct PendingDeepLink {
    pub platform: Platform,
    pub deployment_id: String,
    pub settings: DeepLinkSettings,
    pub course_id: i64,
    pub user_id: i64,
    at: Instant,
}

#[derive(Debug, Default)]
pub(crate) struct PendingDeepLinks(std::sync::Mutex<HashMap<String, PendingDeepLink>>);

/// The origin (scheme and host) of a URL.
pub fn origin(u: &str) -> String {
    u.splitn(4, '/').take(3).collect::<Vec<_>>().join("/")
}

/// What a checked launch says.
#[derive(Debug, Clone)]
pub struct Claims {
    pub subject: String,
    pub names: Vec<String>,
    pub email: Option<String>,
    /// The LIS roles as sent.
    pub roles: Vec<String>,
    pub deployment_id: String,
    pub context_id: Option<String>,
    pub context_title: Option<String>,
    pub custom: serde_json::Map<String, Value>,
    pub nrps_url: Option<String>,
    pub lineitems_url: Option<String>,
    pub lineitem_url: Option<String>,
    pub deep_link: Option<DeepLinkSettings>,
}

impl Claims {
    /// The role in the course: Instructor (and its sub-roles, Administrator, Content
    /// Developer, Teaching Assistant) make an instructor; anything else a student.
    pub fn course_role(&self) -> Role {
        role_of(&self.roles)
    }
}

/// The LIS context (membership) roles: only these say what someone is in this course (an
/// institution or system role says what they are elsewhere).
const MEMBERSHIP: &str = "http://purl.imsglobal.org/vocab/lis/v2/membership#";
const INSTRUCTOR_SUB: &str = "http://purl.imsglobal.org/vocab/lis/v2/membership/Instructor#";

/// The course role of a list of LIS role URIs: a context role of Instructor (or one of its
/// sub-roles), Administrator or ContentDeveloper teaches; anything else (Learner, Mentor,
/// an institution's or the system's roles) does not. The short names of LTI 1.1
/// ("Instructor") count as context roles.
pub fn role_of(roles: &[String]) -> Role {
    let teaching = |name: &str| matches!(name, "Instructor" | "Administrator" | "ContentDeveloper");
    let teaches = roles.iter().any(|r| {
        if let Some(name) = r.strip_prefix(MEMBERSHIP) {
            teaching(name)
        } else {
            r.starts_with(INSTRUCTOR_SUB) || (!r.contains([':', '/', '#']) && teaching(r))
        }
    });
    if teaches {
        Role::Instructor
    } else {
        Role::Student
    }
}

fn s(v: &Value) -> Option<String> {
    v.as_str().filter(|x| !x.is_empty()).map(|x| x.chars().take(1000).collect())
}

fn parse(c: &Value) -> Result<Claims, LtiError> {
    let bad = |m: &str| LtiError::Refused(format!("id_token: {m}"));
    if c[claim::VERSION].as_str() != Some("1.3.0") {
        return Err(bad("the LTI version claim must be 1.3.0"));
    }
    let message_type = s(&c[claim::MESSAGE_TYPE]).ok_or_else(|| bad("no message_type claim"))?;
    if message_type != "LtiResourceLinkRequest" && message_type != "LtiDeepLinkingRequest" {
        return Err(bad(&format!("the message type {message_type:?} is not one this tool takes")));
    }
    let subject = s(&c["sub"])
        .filter(|x| x.len() <= 255)
        .ok_or_else(|| bad("no subject (sub): anonymous launches are not taken"))?;
    let local = s(&c["email"]).and_then(|e| e.split_once('@').map(|x| x.0.to_string()));
    let names = [s(&c["preferred_username"]), local, s(&c["name"])].into_iter().flatten().collect();
    let roles = c[claim::ROLES].as_array().map(|a| a.iter().filter_map(s).collect()).unwrap_or_default();
    let ags = &c[claim::AGS];
    let dl = &c[claim::DEEP_LINKING];
    let deep_link = if message_type == "LtiDeepLinkingRequest" {
        Some(DeepLinkSettings {
            return_url: s(&dl["deep_link_return_url"])
                .ok_or_else(|| bad("a deep-linking request without its return URL"))?,
            data: dl.get("data").cloned().filter(|d| !d.is_null()),
            accept_types: dl["accept_types"].as_array().map(|a| a.iter().filter_map(s).collect()).unwrap_or_default(),
        })
    } else {
        None
    };
    let context_id = s(&c[claim::CONTEXT]["id"]);
    if c[claim::CONTEXT]["id"].as_str().is_some_and(|x| x.len() > 255) {
        return Err(bad("the context id is longer than 255 characters"));
    }
    Ok(Claims {
        subject,
        names,
        email: s(&c["email"]).filter(|e| e.len() <= 254),
        roles,
        deployment_id: s(&c[claim::DEPLOYMENT_ID]).ok_or_else(|| bad("no deployment_id claim"))?,
        context_id,
        context_title: s(&c[claim::CONTEXT]["title"]).or_else(|| s(&c[claim::CONTEXT]["label"])),
        custom: c[claim::CUSTOM].as_object().cloned().unwrap_or_default(),
        nrps_url: s(&c[claim::NRPS]["context_memberships_url"]),
        lineitems_url: s(&ags["lineitems"]),
        lineitem_url: s(&ags["lineitem"]),
        deep_link,
    })
}

impl Lti {
    /// Answers a login initiation: the platform's authorization URL to send the browser to
    /// (with a new state and nonce), and the value of the cookie that binds the login to
    /// this browser.
    pub async fn begin_login(&self, q: &LoginRequest, launch_url: &str) -> Result<(String, String), LtiError> {
        let p = self.platform_of(&q.iss, q.client_id.as_deref()).await?;
        if let Some(d) = &q.lti_deployment_id {
            if !p.deployments.contains(d) {
                return Err(LtiError::Unknown(format!("the deployment {d:?} is not registered for {}", p.name)));
            }
        }
        // The link must point at this tool (a login for another tool's address is not ours).
        if origin(&q.target_link_uri) != origin(launch_url) {
            return Err(LtiError::Refused(format!(
                "target_link_uri: {:?} is not this tool ({})",
                q.target_link_uri,
                origin(launch_url)
            )));
        }
        if q.login_hint.is_empty() || q.login_hint.len() > 2000 {
            return Err(LtiError::Refused("login_hint: must be 1-2000 characters".into()));
        }
        let (state, nonce, binding) = (random_hex(24), random_hex(24), random_hex(24));
        {
            let mut m = self.pending.0.lock().expect("lti lock");
            make_room(&mut m, |l| l.at, LOGIN_FOR, MAX_PENDING);
            m.insert(
                state.clone(),
                Login { platform: p.id, nonce: nonce.clone(), binding: sha256(&binding), at: Instant::now() },
            );
        }
        let mut q2 = form_urlencoded::Serializer::new(String::new());
        q2.append_pair("scope", "openid")
            .append_pair("response_type", "id_token")
            .append_pair("response_mode", "form_post")
            .append_pair("prompt", "none")
            .append_pair("client_id", &p.client_id)
            .append_pair("redirect_uri", launch_url)
            .append_pair("login_hint", &q.login_hint)
            .append_pair("state", &state)
            .append_pair("nonce", &nonce);
        if let Some(h) = &q.lti_message_hint {
            q2.append_pair("lti_message_hint", h);
        }
        let sep = if p.auth_login_url.contains('?') { '&' } else { '?' };
        Ok((format!("{}{sep}{}", p.auth_login_url, q2.finish()), binding))
    }

    /// Checks a launch (see the module's doc); `binding` is the login cookie, required when
    /// `need_binding` (behind TLS).
    pub async fn launch(
        &self,
        id_token: &str,
        state: &str,
        binding: Option<&str>,
        need_binding: bool,
    ) -> Result<(Platform, Claims), LtiError> {
        let login = self.pending.0.lock().expect("lti lock").remove(state);
        let Some(login) = login.filter(|l| l.at.elapsed() < LOGIN_FOR) else {
            return Err(LtiError::Refused(
                "state: this launch's login is unknown, used already or older than 10 minutes; launch again from the LMS"
                    .into(),
            ));
        };
        match binding {
            Some(b) if !same(&sha256(b), &login.binding) => {
                return Err(LtiError::Refused("state: this launch was begun in another browser".into()))
            }
            None if need_binding => {
                return Err(LtiError::Refused(
                    "state: the login cookie did not come back; allow the gateway's cookies (open the tool in a new window)"
                        .into(),
                ))
            }
            _ => {}
        }
        let p =
            self.platform(login.platform).await?.ok_or_else(|| LtiError::Unknown("the LMS was unregistered".into()))?;
        let c = self
            .remote
            .verify(&p.jwks_url, id_token, &Expect { issuer: &p.issuer, audience: &p.client_id })
            .await
            .map_err(|e| match e {
                JwtError::Keys { .. } => LtiError::Platform(e.to_string()),
                JwtError::Invalid(m) => LtiError::Refused(format!("id_token: {m}")),
            })?;
        let nonce = c["nonce"].as_str().unwrap_or("");
        if !same(nonce.as_bytes(), login.nonce.as_bytes()) {
            return Err(LtiError::Refused("id_token: its nonce is not this login's".into()));
        }
        let claims = parse(&c)?;
        if !p.deployments.contains(&claims.deployment_id) {
            return Err(LtiError::Unknown(format!(
                "id_token: the deployment {:?} is not registered for {}",
                claims.deployment_id, p.name
            )));
        }
        // The nonce once: a token replayed (even with a new login's state) is refused.
        let exp = c["exp"].as_u64().unwrap_or(0).max(now_s()) + LEEWAY_S;
        let nonce = nonce.to_string();
        let now_ms = (now_s() * 1000) as i64;
        let fresh = self
            .store
            .write_ok(move |cx| {
                let nonce = nonce.clone();
                Box::pin(async move {
                    sqlx::query("DELETE FROM seen_nonces WHERE expires_ms < ?").bind(now_ms).execute(&mut *cx).await?;
                    let r = sqlx::query("INSERT OR IGNORE INTO seen_nonces (nonce, expires_ms) VALUES (?, ?)")
                        .bind(nonce)
                        .bind((exp * 1000) as i64)
                        .execute(&mut *cx)
                        .await?;
                    Ok(r.rows_affected() == 1)
                })
            })
            .await?;
        if !fresh {
            return Err(LtiError::Refused("id_token: this token was used already (a replay)".into()));
        }
        Ok((p, claims))
    }

    /// Keeps a deep-linking request until the instructor chooses; its id.
    pub fn hold_deep_link(&self, platform: Platform, claims: &Claims, course_id: i64, user_id: i64) -> Option<String> {
        let settings = claims.deep_link.clone()?;
        let id = random_hex(16);
        let mut m = self.deep_links.0.lock().expect("lti lock");
        make_room(&mut m, |d| d.at, DEEP_LINK_FOR, MAX_PENDING);
        m.insert(
            id.clone(),
            PendingDeepLink {
                platform,
                deployment_id: claims.deployment_id.clone(),
                settings,
                course_id,
                user_id,
                at: Instant::now(),
            },
        );
        Some(id)
    }

    /// The deep-linking request `id` if `user_id` made it and it is young.
    pub fn deep_link(&self, id: &str, user_id: i64) -> Option<PendingDeepLink> {
        let m = self.deep_links.0.lock().expect("lti lock");
        m.get(id).filter(|d| d.user_id == user_id && d.at.elapsed() < DEEP_LINK_FOR).cloned()
    }

    /// Ends the deep-linking request `id` (answered).
    pub fn end_deep_link(&self, id: &str) {
        self.deep_links.0.lock().expect("lti lock").remove(id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lis_roles_map_to_the_course_role() {
        let r = |v: &[&str]| role_of(&v.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert_eq!(r(&["http://purl.imsglobal.org/vocab/lis/v2/membership#Learner"]), Role::Student);
        assert_eq!(r(&["http://purl.imsglobal.org/vocab/lis/v2/membership#Instructor"]), Role::Instructor);
        assert_eq!(
            r(&["http://purl.imsglobal.org/vocab/lis/v2/membership/Instructor#TeachingAssistant"]),
            Role::Instructor
        );
        assert_eq!(r(&["http://purl.imsglobal.org/vocab/lis/v2/institution/person#Student"]), Role::Student);
        assert_eq!(r(&[]), Role::Student);
        assert_eq!(r(&["Instructor"]), Role::Instructor, "the short form of LTI 1.1");
        // What someone is elsewhere, or a look-alike, does not make a teacher here.
        for v in [
            "http://purl.imsglobal.org/vocab/lis/v2/institution/person#Instructor",
            "http://purl.imsglobal.org/vocab/lis/v2/membership#Mentor",
            "urn:evil#Instructor",
            "http://purl.imsglobal.org/vocab/lis/v2/system/person#Administrator",
        ] {
            assert_eq!(r(&["http://purl.imsglobal.org/vocab/lis/v2/membership#Learner", v]), Role::Student, "{v}");
        }
    }

    #[test]
    fn a_launch_must_say_lti_1_3_and_a_known_message() {
        let mut c = serde_json::json!({
            claim::VERSION: "1.3.0", claim::MESSAGE_TYPE: "LtiResourceLinkRequest", "sub": "7",
            claim::DEPLOYMENT_ID: "d1", claim::CONTEXT: {"id": "c1", "title": "Control 2"},
        });
        let ok = parse(&c).unwrap();
        assert_eq!((ok.subject.as_str(), ok.context_title.as_deref()), ("7", Some("Control 2")));
        c[claim::MESSAGE_TYPE] = "LtiSubmissionReviewRequest".into();
        assert!(parse(&c).unwrap_err().to_string().contains("not one this tool takes"));
        c[claim::MESSAGE_TYPE] = "LtiDeepLinkingRequest".into();
        assert!(parse(&c).unwrap_err().to_string().contains("return URL"));
        c[claim::VERSION] = "1.1".into();
        assert!(parse(&c).unwrap_err().to_string().contains("1.3.0"));
    }
}
