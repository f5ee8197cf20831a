//! The HTTP API across the fleet (see `fleet/`): a request for another gateway's rig is
//! forwarded to it with the caller's identity signed, and its answer relayed; and this
//! gateway's side as an owner: a descriptor of each rig, and the forwarded requests for its
//! rigs, opened, checked and run through the same code as its own HTTP routes (the
//! caller's rules are the owner's: roles, the lease, quotas, visibility).

use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde_json::{json, Value};

use super::error::{ApiError, ApiResult};
use crate::auth::principal::Scopes;
use crate::auth::Principal;
use crate::domain::ExperimentId;
use crate::dto::ExperimentRequest;
use crate::fleet::envelope::{answer_mac, descriptor_mac, Refused, Vouched};
use crate::fleet::{Answer, Descriptor, FleetError};
use crate::state::AppState;

impl From<FleetError> for ApiError {
    fn from(e: FleetError) -> Self {
        match e {
            FleetError::Unknown(_) => Self::NotFound(e.to_string()),
            FleetError::Offline(_) | FleetError::NoSession | FleetError::Timeout { .. } | FleetError::NoCredential => {
                Self::Unavailable(e.to_string())
            }
            FleetError::Garbled { .. } | FleetError::Zenoh(_) => Self::Internal(e.to_string()),
        }
    }
}

/// The owner's answer as this gateway's response: its status and body, problem+json for an
/// error. A refusal of the envelope itself (401 at the owner) is this gateway's fault, not
/// the caller's: 502, naming the rig's gateway.
fn relay(rig: &str, a: Answer, ok: impl FnOnce(Value) -> Value) -> Response {
    let status = StatusCode::from_u16(a.status).unwrap_or(StatusCode::BAD_GATEWAY);
    if status.is_success() {
        return (status, axum::Json(ok(a.body))).into_response();
    }
    let mut body = a.body;
    let status = if status == StatusCode::UNAUTHORIZED {
        body["detail"] = json!(format!(
            "rig {rig}'s gateway refused this gateway's forwarded request: {}",
            body["detail"].as_str().unwrap_or("")
        ));
        body["status"] = json!(502);
        StatusCode::BAD_GATEWAY
    } else {
        status
    };
    (status, [(header::CONTENT_TYPE, "application/problem+json")], body.to_string()).into_response()
}

/// The fleet id of experiment `id` on `rig` in a body's `id` and links.
fn fleet_ids(rig: &str, mut v: Value) -> Value {
    if let Some(id) = v["id"].as_i64() {
        let fid = format!("{rig}:{id}");
        v["links"] = json!({"self": format!("/api/v1/experiments/{fid}")});
        v["id"] = json!(fid);
    }
    v
}

/// `POST /api/v1/experiments` for another gateway's rig.
pub async fn forward_submit(
    state: &AppState,
    p: &Principal,
    headers: &HeaderMap,
    req: ExperimentRequest,
    wait: Option<f64>,
) -> ApiResult<Response> {
    let rig = req.rig.clone();
    let body = json!({"request": req, "lease_epoch": super::access::lease_epoch(headers)?});
    let a = state.fleet.forward(p, &rig, state.fleet.keys.forward(&rig), "submit", body).await?;
    let id = a.body["id"].as_i64().filter(|_| a.status == 202);
    let mut r = match (id, wait) {
        // Run and wait: the owner's record once it ended, as the long-poll gets it.
        // If that read fails, the submission's own answer (202, its id) is the answer.
        (Some(id), Some(w)) => match forward_get(state, p, &rig, id, Some(w)).await {
            Ok(mut r) if r.status() == StatusCode::OK => {
                *r.status_mut() = StatusCode::CREATED;
                if let Some(e) = a.body["lease_epoch"].as_u64() {
                    r.headers_mut().insert("lease-epoch", e.into());
                }
                r
            }
            other => {
                let why = match other {
                    Ok(r) => format!("the owner answered {}", r.status()),
                    Err(e) => e.to_string(),
                };
                tracing::warn!(rig, id, why, "a forwarded submission's wait ended without its record: answered 202");
                relay(&rig, a, |b| fleet_ids(&rig, b))
            }
        },
        _ => relay(&rig, a, |b| fleet_ids(&rig, b)),
    };
    if let Some(id) = id {
        if let Ok(v) = format!("/api/v1/experiments/{rig}:{id}").parse() {
            r.headers_mut().insert(header::LOCATION, v);
        }
    }
    Ok(r)
}

/// `GET /api/v1/experiments/{rig}:{id}`: another gateway's record.
pub async fn forward_get(
    state: &AppState,
    p: &Principal,
    rig: &str,
    id: i64,
    wait: Option<f64>,
) -> ApiResult<Response> {
    let wait = wait.map(|w| w.min(crate::fleet::FORWARDED_WAIT_MAX_S));
    let a = state.fleet.forward(p, rig, state.fleet.keys.forward(rig), "get", json!({"id": id, "wait": wait})).await?;
    Ok(relay(rig, a, |b| fleet_ids(rig, b)))
}

/// An error as the owner answers it: its status and problem+json body.
async fn answer_of(e: ApiError) -> Answer {
    let r = e.into_response();
    let status = r.status().as_u16();
    let bytes = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap_or_default();
    Answer { status, body: serde_json::from_slice(&bytes).unwrap_or(Value::Null) }
}

/// The caller a forwarded request speaks for, under this gateway's rules: a local account
/// of that name decides the role (a disabled one is refused); otherwise the role the
/// forwarding gateway vouches for. Reads and writes of experiments only.
async fn principal(state: &AppState, c: &Vouched) -> Result<Principal, ApiError> {
    let role = match state.accounts().user_role(&c.name).await.map_err(|e| ApiError::Internal(e.to_string()))? {
        Some((_, true)) => return Err(ApiError::Forbidden(format!("user {:?} is disabled on this gateway", c.name))),
        Some((role, false)) => role,
        None => c.role,
    };
    let scopes = Scopes::parse("experiments:read,experiments:write").unwrap_or_else(|_| Scopes::all());
    Ok(Principal {
        user_id: 0,
        name: c.name.clone(),
        role,
        scopes,
        by_cookie: false,
        from: Some(format!("fleet:{}", c.via)),
    })
}

/// Runs one forwarded request for `rig`; the answer and the nonce it answers (to sign).
async fn handle(state: &AppState, rig: &str, payload: &[u8]) -> (Answer, Option<String>) {
    let rigs: Vec<String> = state.jobs.rigs().keys().cloned().collect();
    let env = match state.fleet.verifier.open(payload, &state.fleet.name, &rigs, crate::time::now_ms()) {
        Ok(e) => e,
        Err(e) => {
            tracing::warn!(rig, error = %e, "a forwarded request was refused");
            let status = if matches!(e, Refused::Malformed(_)) { 400 } else { 401 };
            let kind = if status == 400 { "bad-request" } else { "unauthenticated" };
            // Unsigned: the sender is no gateway of this fleet, or the envelope is not ours.
            return (
                Answer {
                    status,
                    body: json!({"type": format!("https://rig-gateway.dev/problems/{kind}"),
                                 "title": "Forwarded request refused", "status": status, "detail": e.to_string()}),
                },
                None,
            );
        }
    };
    let nonce = Some(env.nonce.clone());
    let p = match principal(state, &env.caller).await {
        Ok(p) => p,
        Err(e) => return (answer_of(e).await, nonce),
    };
    let r: Result<Answer, ApiError> = async {
        match env.op.as_str() {
            "submit" => {
                let req: ExperimentRequest = serde_json::from_value(env.body["request"].clone())
                    .map_err(|e| ApiError::BadRequest(format!("request: {e}")))?;
                if req.rig != rig {
                    return Err(ApiError::BadRequest(format!("request.rig: {:?} is not this rig ({rig})", req.rig)));
                }
                let epoch = env.body["lease_epoch"].as_u64();
                let a = super::records::submit_as(state, &p, epoch, p.from.clone(), req).await?;
                Ok(Answer { status: 202, body: serde_json::to_value(a).unwrap_or_default() })
            }
            "get" => {
                let id = ExperimentId(env.body["id"].as_i64().unwrap_or(0));
                let v = super::records::record_for(state, &p, id, env.body["wait"].as_f64()).await?;
                if v.rig != rig {
                    return Err(ApiError::NotFound(format!("no experiment {id} on {rig}")));
                }
                Ok(Answer { status: 200, body: serde_json::to_value(v).unwrap_or_default() })
            }
            other => Err(ApiError::BadRequest(format!("op: {other:?} is not submit or get"))),
        }
    }
    .await;
    match r {
        Ok(a) => (a, nonce),
        Err(e) => (answer_of(e).await, nonce),
    }
}

/// This gateway's rig `rig` as the fleet sees it.
fn descriptor(state: &AppState, rig: &str) -> Option<Descriptor> {
    let r = state.jobs.rigs().get(rig)?;
    Some(Descriptor {
        id: rig.to_string(),
        gateway: state.fleet.name.clone(),
        backend: if r.kind().is_hardware() { "hardware" } else { "sim" }.into(),
        pacing: format!("{:?}", r.pacing()).to_lowercase(),
        mounted_payload_kg: r.mounted_payload().mass_kg,
        state: r.snapshot().phase.as_str().into(),
    })
}

/// The owner's side, once the Zenoh session is up: per rig a descriptor queryable and the
/// queryable of forwarded requests. Runs for the gateway's life.
pub async fn serve(state: AppState) {
    let session = state.fleet.session().await;
    let rigs: Vec<String> = state.jobs.rigs().keys().cloned().collect();
    for rig in rigs {
        let keys = state.fleet.keys.clone();
        let (Ok(info), Ok(fwd)) =
            (session.declare_queryable(keys.info(&rig)).await, session.declare_queryable(keys.forward(&rig)).await)
        else {
            tracing::error!(rig, "zenoh: cannot declare the fleet queryables");
            continue;
        };
        let (st, r) = (state.clone(), rig.clone());
        tokio::spawn(async move {
            while let Ok(q) = info.recv_async().await {
                if let Some(d) = descriptor(&st, &r) {
                    let bytes = serde_json::to_vec(&d).unwrap_or_default();
                    // Signed, so that a fleet gateway can tell it from a rogue's.
                    let mac = st.fleet.credential.as_deref().map(|c| descriptor_mac(c, &r, &bytes));
                    let reply = q.reply(q.key_expr().clone(), bytes);
                    let _ = match mac {
                        Some(m) => reply.attachment(m.into_bytes()).await,
                        None => reply.await,
                    };
                }
            }
        });
        let st = state.clone();
        tokio::spawn(async move {
            while let Ok(q) = fwd.recv_async().await {
                let payload = q.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
                let (st, rig) = (st.clone(), rig.clone());
                tokio::spawn(async move {
                    let (a, nonce) = handle(&st, &rig, &payload).await;
                    let bytes = serde_json::to_vec(&a).unwrap_or_default();
                    let mac = st.fleet.credential.as_deref().zip(nonce).map(|(c, n)| answer_mac(c, &n, &bytes));
                    let reply = q.reply(q.key_expr().clone(), bytes);
                    let _ = match mac {
                        Some(m) => reply.attachment(m.into_bytes()).await,
                        None => reply.await,
                    };
                });
            }
        });
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_remote_record_gets_its_fleet_id() {
        let v = super::fleet_ids("arm2", serde_json::json!({"id": 17, "links": {"self": "/api/v1/experiments/17"}}));
        assert_eq!(v["id"], "arm2:17");
        assert_eq!(v["links"]["self"], "/api/v1/experiments/arm2:17");
    }
}
