//! A rig's camera, live (`GET /api/v1/rigs/{id}/camera`: an MJPEG stream; `.../camera/frame`:
//! the latest frame), and a run's video (`GET /api/v1/experiments/{id}/video`: its index;
//! `.../video/{n}`: one frame). The camera itself is `live::camera`.
//!
//! Who sees what: the credential of any live view (`experiments:read`); during a booked slot
//! only its holder and staff (the lease, asked again every second while a stream is open); a
//! frame taken while another user's run is on the arm only by whoever may read that run (the
//! viewer is shown a "private run" card instead); a run's stored video by whoever may read
//! its record.

use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::Deserialize;
use utoipa::IntoParams;

use super::access::require;
use super::error::{ApiError, ApiResult, Problem};
use super::experiments::{visible, IdPath};
use super::extract::ApiQuery;
use super::rigs::RigPath;
use crate::auth::{Principal, Scope};
use crate::booking::Kind;
use crate::dto::{VideoDto, VideoFrameDto};
use crate::live::camera::viewer::{self, Gate, Show, ViewOptions};
use crate::live::camera::{Camera, SCALES};
use crate::live::guard::Credential;
use crate::state::AppState;

/// What a viewer asks of the live stream.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct CameraQuery {
    /// At most this many frames a second, 1-30 (default: the camera's rate).
    #[param(minimum = 1, maximum = 30)]
    fps: Option<u32>,
    /// 1/scale of the camera's width and height, 1-4 (default 1: the camera's own size).
    #[param(minimum = 1, maximum = 4)]
    scale: Option<u32>,
}

fn camera_of(state: &AppState, id: &str) -> ApiResult<Arc<Camera>> {
    let rig = state.jobs.rigs().get(id).ok_or_else(|| ApiError::NotFound(format!("no rig {id:?}")))?;
    rig.camera().cloned().ok_or_else(|| {
        ApiError::NotFound(format!(
            "rig {id:?} has no camera (the gateway's config sets one with [[rigs]] camera = ...)"
        ))
    })
}

fn options(cam: &Camera, q: &CameraQuery) -> ApiResult<ViewOptions> {
    let fps = q.fps.unwrap_or(cam.config.fps);
    if !(1..=30).contains(&fps) {
        return Err(ApiError::invalid("fps", format!("must be in [1, 30], got {fps}")));
    }
    let scale = q.scale.unwrap_or(1);
    if !SCALES.contains(&scale) {
        return Err(ApiError::invalid("scale", format!("must be in [1, 4], got {scale}")));
    }
    Ok(ViewOptions { fps, scale })
}

/// Why `p` may not see rig `rig`'s camera now: a slot of another user (None: it may).
fn lease_gate(state: &AppState, rig: &str, p: &Principal) -> Gate {
    let leases = state.jobs.leases().clone();
    let (rig, p) = (rig.to_string(), p.clone());
    Arc::new(move || {
        let l = leases.get(&rig);
        let b = l.holder.as_ref().filter(|b| !crate::jobs::lease::holds(b, &p))?;
        Some(format!(
            "rig {rig:?} is {} until {}: during a slot only its holder and instructors see its camera",
            if b.kind == Kind::Maintenance { "blocked for maintenance" } else { "booked by another user" },
            crate::time::rfc3339(b.end_ms)
        ))
    })
}

/// The lease rule of [`lease_gate`] for every rig, for a Foxglove session's camera channels.
pub(crate) fn foxglove_gate(state: &AppState, p: &Principal) -> crate::live::foxglove::CameraGate {
    let state = state.clone();
    let p = p.clone();
    Arc::new(move |rig: &str| lease_gate(&state, rig, &p)())
}

/// The rig's camera, live: an MJPEG stream (multipart/x-mixed-replace, one JPEG a part),
/// what an `<img>` shows. Each part says `X-Camera-State` (live, private, booked, lost,
/// connecting); a live frame's part also `X-Frame-Seq` and `X-Frame-Timestamp` (UNIX ns when
/// it arrived). A slow client skips frames.
#[utoipa::path(get, path = "/api/v1/rigs/{id}/camera", tag = "rigs", params(RigPath, CameraQuery),
    responses(
        (status = 200, description = "The MJPEG stream", content_type = "multipart/x-mixed-replace"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "The rig is booked by another user now"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig, or no camera"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn stream(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<CameraQuery>,
    credential: Option<Extension<Credential>>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsRead)?;
    let cam = camera_of(&state, &id)?;
    let opts = options(&cam, &q)?;
    let gate = lease_gate(&state, &id, &p);
    if let Some(why) = gate() {
        return Err(ApiError::Forbidden(why));
    }
    let guard = state.live.guards.enter(credential.map(|Extension(c)| c));
    let body = viewer::body(cam, p, opts, gate, guard);
    Ok((
        [
            (header::CONTENT_TYPE, viewer::content_type()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            // nginx buffers a proxied body unless told not to: a stream must not wait.
            (header::HeaderName::from_static("x-accel-buffering"), "no".to_string()),
        ],
        body,
    )
        .into_response())
}

/// The rig's latest camera frame, one JPEG (`X-Frame-Seq`, `X-Frame-Timestamp` as in the
/// stream): for a script that wants a picture, not a stream.
#[utoipa::path(get, path = "/api/v1/rigs/{id}/camera/frame", tag = "rigs", params(RigPath, CameraQuery),
    responses(
        (status = 200, description = "The frame", content_type = "image/jpeg"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "The rig is booked by another user, or runs another user's experiment"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig, or no camera"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter"),
        (status = 503, body = Problem, content_type = "application/problem+json",
            description = "The camera is lost or has given no frame yet")))]
pub async fn frame(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<CameraQuery>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsRead)?;
    let cam = camera_of(&state, &id)?;
    let opts = options(&cam, &q)?;
    let withheld = lease_gate(&state, &id, &p)();
    let mut rx = cam.subscribe(opts.scale);
    // Frames are made on demand (a lower resolution, a synthetic camera nobody watched):
    // wait for the first, briefly.
    if rx.borrow().is_none() && cam.status().health == crate::live::camera::Health::Live {
        let _ = tokio::time::timeout(std::time::Duration::from_secs(2), rx.changed()).await;
    }
    let f = rx.borrow().clone();
    match viewer::decide(&cam, &p, f.as_deref(), withheld.as_deref()) {
        Show::Frame(_) => {
            let f = f.ok_or_else(|| ApiError::Internal("the frame went away".into()))?;
            Ok((
                [
                    (header::CONTENT_TYPE, "image/jpeg".to_string()),
                    (header::CACHE_CONTROL, "no-store".to_string()),
                    (header::HeaderName::from_static("x-frame-seq"), f.seq.to_string()),
                    (header::HeaderName::from_static("x-frame-timestamp"), state.live.unix_ns(f.mono_ns).to_string()),
                    (header::HeaderName::from_static("x-camera-state"), "live".to_string()),
                ],
                f.jpeg.clone(),
            )
                .into_response())
        }
        Show::Withheld(why) => Err(ApiError::Forbidden(why)),
        Show::Private => Err(ApiError::Forbidden(format!(
            "rig {id:?} is running another user's experiment: its video is private until it ends"
        ))),
        Show::Lost(why) => Err(ApiError::Unavailable(format!("the camera of rig {id:?} is lost {why}"))),
        Show::Waiting => Err(ApiError::Unavailable(format!("the camera of rig {id:?} has given no frame yet"))),
    }
}

/// A run's video: the index of the frames kept with its record (a realtime run on a rig
/// with a camera), each with its time `t` on the samples' time base (s from the first
/// sample). The frames themselves: `GET /api/v1/experiments/{id}/video/{n}`; in Foxglove,
/// the MCAP export's `/experiments/{id}/camera` channel.
#[utoipa::path(get, path = "/api/v1/experiments/{id}/video", tag = "experiments", params(IdPath),
    responses((status = 200, body = VideoDto),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment")))]
pub async fn video(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<VideoDto>> {
    require(&p, Scope::ExperimentsRead)?;
    let (id, row) = visible(&state, &p, &id).await?;
    let index = state.jobs.store().frame_index(id).await?;
    let bytes: u64 = index.iter().map(|f| f.bytes).sum();
    let budget = state.config.camera_record.budget_bytes;
    let largest = index.iter().map(|f| f.bytes).max().unwrap_or(0);
    let note = match index.last() {
        None if row.pacing == "batch" => Some("a batch run has no video: it never touches the rig".to_string()),
        None => Some("no video was kept: the rig has no camera, or it was lost during the run".to_string()),
        Some(last) if bytes + largest > budget => Some(format!(
            "the video reached the run's budget ([storage] camera_mb_per_run, {:.0} MB) at t = {:.2} s; \
             the rest of the run was not kept",
            budget as f64 / 1e6,
            last.t
        )),
        Some(_) => None,
    };
    Ok(Json(VideoDto {
        experiment: id.0,
        rig: row.rig,
        note,
        bytes,
        frames: index
            .into_iter()
            .map(|f| VideoFrameDto { n: f.seq, t: f.t, width: f.width, height: f.height, bytes: f.bytes })
            .collect(),
    }))
}

/// Path parameters of one stored frame. For the OpenAPI document only.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)]
pub struct FramePath {
    /// Experiment id (positive integer).
    #[param(minimum = 1)]
    id: i64,
    /// The frame's number in the run's video index, from 0.
    #[param(minimum = 0)]
    n: u32,
}

/// One frame of a run's video, JPEG (`X-Frame-T`: its time in the run, s).
#[utoipa::path(get, path = "/api/v1/experiments/{id}/video/{n}", tag = "experiments", params(FramePath),
    responses((status = 200, description = "The frame", content_type = "image/jpeg"),
        (status = 404, body = Problem, content_type = "application/problem+json",
            description = "No such experiment, or no such frame"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad frame number")))]
pub async fn video_frame(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path((id, n)): Path<(String, String)>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsRead)?;
    let (id, _) = visible(&state, &p, &id).await?;
    let n: u32 = n.parse().map_err(|_| ApiError::invalid("n", format!("must be a frame number from 0, got {n:?}")))?;
    let f = state.jobs.store().frame(id, n).await?.ok_or_else(|| {
        ApiError::NotFound(format!(
            "experiment {id} has no video frame {n} (its index: GET /api/v1/experiments/{id}/video)"
        ))
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/jpeg".to_string()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            (header::HeaderName::from_static("x-frame-t"), format!("{:.6}", f.t)),
        ],
        f.data,
    )
        .into_response())
}
