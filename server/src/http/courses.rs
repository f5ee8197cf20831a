//! `/api/v1/courses` and `/api/v1/assignments`: courses with their members and booking
//! policy, assignments graded from a run's metrics, a student's runs for them and the
//! class's scores. Who may: a course's members see it; its instructors (and admins) change
//! it, place assignments and read everyone's scores; a student reads their own. Someone in
//! one course has no say in another (403), whatever their gateway role (admins excepted).

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::ToSchema;

use super::access::{from, lease_epoch, require};
use super::error::{ApiError, ApiResult, Problem};
use super::extract::ApiJson;
use crate::auth::{Principal, Role, Scope};
use crate::classes::{Assignment, Course, Member, NewAssignment, NewCourse, RunScore, Standing};
use crate::dto::{AcceptedDto, ExperimentRequest};
use crate::state::AppState;

/// A course as its member sees it.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct CourseView {
    #[serde(flatten)]
    pub course: Course,
    /// The caller's role in it (admins who are not members: "admin").
    pub my_role: Role,
    pub assignments: Vec<Assignment>,
}

/// An assignment as its course's member sees it: a student their runs, an instructor the
/// class's standings.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct AssignmentView {
    #[serde(flatten)]
    pub assignment: Assignment,
    pub my_role: Role,
    /// The caller's own runs for it, newest first.
    pub my_runs: Vec<RunScore>,
    /// The caller's best score so far.
    pub my_best: Option<f64>,
    pub max_score: f64,
}

/// The class's scores in an assignment (its instructors).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ScoresView {
    pub assignment_id: i64,
    pub max_score: f64,
    /// Every student of the course, with their best.
    pub standings: Vec<Standing>,
    /// Every run made for it, newest first.
    pub runs: Vec<RunScore>,
}

/// `PUT /api/v1/courses/{id}/members/{name}`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MemberRole {
    /// "student" or "instructor".
    pub role: Role,
}

/// `POST /api/v1/courses/{id}/roster/sync`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct RosterSync {
    pub enrolled: u64,
    pub removed: u64,
}

/// The caller's role in course `id`: admins may act in any; anyone else must be a member.
pub(super) async fn role_in(state: &AppState, p: &Principal, id: i64) -> ApiResult<Role> {
    let _ = state.classes.course(id).await?;
    // An admin acts as one in every course, a member or not.
    if p.role == Role::Admin {
        return Ok(Role::Admin);
    }
    if let Some(r) = state.classes.role_in(id, p.user_id).await? {
        return Ok(r);
    }
    Err(ApiError::Forbidden(format!("you are not in course {id}")))
}

/// A path's id: a positive integer, else no such thing (404).
pub(super) fn id_of(what: &str, s: &str) -> ApiResult<i64> {
    s.parse::<i64>().ok().filter(|v| *v > 0).ok_or_else(|| ApiError::NotFound(format!("no {what} {s:?}")))
}

fn teaches(r: Role) -> bool {
    r >= Role::Instructor
}

fn must_teach(r: Role, id: i64) -> ApiResult<()> {
    if teaches(r) {
        Ok(())
    } else {
        Err(ApiError::Forbidden(format!("only the instructors of course {id} may do this")))
    }
}

fn rig_ids(state: &AppState) -> Vec<String> {
    let mut v: Vec<String> = state.jobs.rigs().keys().cloned().collect();
    v.sort();
    v
}

/// The courses the caller is in (admins: every course).
#[utoipa::path(get, path = "/api/v1/courses", tag = "classes",
    responses((status = 200, body = Vec<Course>, description = "The caller's courses")))]
pub async fn list(State(state): State<AppState>, Extension(p): Extension<Principal>) -> ApiResult<Json<Vec<Course>>> {
    require(&p, Scope::ExperimentsRead)?;
    let all = if p.role == Role::Admin { None } else { Some(p.user_id) };
    Ok(Json(state.classes.courses(all).await?.into_iter().map(|(c, _)| c).collect()))
}

/// Makes a course (instructors and admins); an instructor who makes one teaches it.
#[utoipa::path(post, path = "/api/v1/courses", tag = "classes", request_body = NewCourse,
    responses((status = 201, body = Course, description = "Made"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "A student"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn create(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    ApiJson(c): ApiJson<NewCourse>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsWrite)?;
    if !p.role.staff() {
        return Err(ApiError::Forbidden("only instructors and admins make courses".into()));
    }
    let teacher = (p.role == Role::Instructor).then_some(p.user_id);
    let course = state.classes.create_course(c, teacher, &rig_ids(&state)).await?;
    state
        .accounts
        .audit(
            &p.name,
            "course.create",
            Some(&format!("course {}", course.id)),
            from(&p).as_deref(),
            Some(&course.title),
        )
        .await;
    Ok((StatusCode::CREATED, [(header::LOCATION, format!("/api/v1/courses/{}", course.id))], Json(course))
        .into_response())
}

/// A course, with the caller's role and its assignments.
#[utoipa::path(get, path = "/api/v1/courses/{id}", tag = "classes", params(("id" = i64, Path)),
    responses((status = 200, body = CourseView),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not in the course"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such course")))]
pub async fn get_one(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<CourseView>> {
    require(&p, Scope::ExperimentsRead)?;
    let id = id_of("course", &id)?;
    let my_role = role_in(&state, &p, id).await?;
    Ok(Json(CourseView {
        course: state.classes.course(id).await?,
        my_role,
        assignments: state.classes.assignments(id).await?,
    }))
}

/// A course's members (its instructors).
#[utoipa::path(get, path = "/api/v1/courses/{id}/members", tag = "classes", params(("id" = i64, Path)),
    responses((status = 200, body = Vec<Member>),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not its instructor"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such course")))]
pub async fn members(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<Vec<Member>>> {
    require(&p, Scope::ExperimentsRead)?;
    let id = id_of("course", &id)?;
    must_teach(role_in(&state, &p, id).await?, id)?;
    Ok(Json(state.classes.members(id).await?))
}

/// Puts a user in the course, or changes their role there (its instructors).
#[utoipa::path(put, path = "/api/v1/courses/{id}/members/{name}", tag = "classes", request_body = MemberRole,
    params(("id" = i64, Path), ("name" = String, Path)),
    responses((status = 204, description = "Enrolled"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not its instructor"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such course or user"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad role")))]
pub async fn enrol(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path((id, name)): Path<(String, String)>,
    ApiJson(m): ApiJson<MemberRole>,
) -> ApiResult<StatusCode> {
    require(&p, Scope::ExperimentsWrite)?;
    let id = id_of("course", &id)?;
    must_teach(role_in(&state, &p, id).await?, id)?;
    if m.role == Role::Admin {
        return Err(ApiError::invalid("role", "must be student or instructor"));
    }
    let (uid, _) =
        state.accounts.user_id(&name).await?.ok_or_else(|| ApiError::NotFound(format!("no user {name:?}")))?;
    state.classes.enrol(id, uid, m.role, "manual").await?;
    let what = format!("{name} as {}", m.role.as_str());
    state
        .accounts
        .audit(&p.name, "course.enrol", Some(&format!("course {id}")), from(&p).as_deref(), Some(&what))
        .await;
    Ok(StatusCode::NO_CONTENT)
}

/// Takes a user out of the course (its instructors).
#[utoipa::path(delete, path = "/api/v1/courses/{id}/members/{name}", tag = "classes",
    params(("id" = i64, Path), ("name" = String, Path)),
    responses((status = 204, description = "Taken out"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not its instructor"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "Not a member")))]
pub async fn unenrol(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path((id, name)): Path<(String, String)>,
) -> ApiResult<StatusCode> {
    require(&p, Scope::ExperimentsWrite)?;
    let id = id_of("course", &id)?;
    must_teach(role_in(&state, &p, id).await?, id)?;
    let (uid, _) =
        state.accounts.user_id(&name).await?.ok_or_else(|| ApiError::NotFound(format!("no user {name:?}")))?;
    if !state.classes.unenrol(id, uid).await? {
        return Err(ApiError::NotFound(format!("{name:?} is not in course {id}")));
    }
    state
        .accounts
        .audit(&p.name, "course.unenrol", Some(&format!("course {id}")), from(&p).as_deref(), Some(&name))
        .await;
    Ok(StatusCode::NO_CONTENT)
}

/// Brings the roster from the course's LMS (Names and Role Provisioning): its active
/// members enrolled, those the LMS no longer lists taken out (its instructors).
#[utoipa::path(post, path = "/api/v1/courses/{id}/roster/sync", tag = "classes", params(("id" = i64, Path)),
    responses((status = 200, body = RosterSync),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not its instructor"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such course"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The course has no LMS roster, or the LMS refused")))]
pub async fn sync_roster(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<RosterSync>> {
    require(&p, Scope::ExperimentsWrite)?;
    let id = id_of("course", &id)?;
    must_teach(role_in(&state, &p, id).await?, id)?;
    let (enrolled, removed) = state.classes.sync_roster(id).await?;
    let what = format!("{enrolled} enrolled, {removed} removed");
    state
        .accounts
        .audit(&p.name, "course.roster-sync", Some(&format!("course {id}")), from(&p).as_deref(), Some(&what))
        .await;
    Ok(Json(RosterSync { enrolled, removed }))
}

/// Places an assignment in the course (its instructors): the experiment (request fields it
/// fixes) and the criteria on the run's metrics that earn points.
#[utoipa::path(post, path = "/api/v1/courses/{id}/assignments", tag = "classes", request_body = NewAssignment,
    params(("id" = i64, Path)),
    responses((status = 201, body = Assignment, description = "Placed"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not its instructor"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such course"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn create_assignment(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiJson(a): ApiJson<NewAssignment>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsWrite)?;
    let id = id_of("course", &id)?;
    must_teach(role_in(&state, &p, id).await?, id)?;
    let course = state.classes.course(id).await?;
    let rigs = course.rigs.clone().unwrap_or_else(|| rig_ids(&state));
    let a = state.classes.create_assignment(id, a, &rigs).await?;
    state
        .accounts
        .audit(&p.name, "assignment.create", Some(&format!("assignment {}", a.id)), from(&p).as_deref(), Some(&a.title))
        .await;
    Ok((StatusCode::CREATED, [(header::LOCATION, format!("/api/v1/assignments/{}", a.id))], Json(a)).into_response())
}

/// An assignment, with the caller's runs for it.
#[utoipa::path(get, path = "/api/v1/assignments/{id}", tag = "classes", params(("id" = i64, Path)),
    responses((status = 200, body = AssignmentView),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not in its course"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such assignment")))]
pub async fn assignment(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<AssignmentView>> {
    require(&p, Scope::ExperimentsRead)?;
    let id = id_of("assignment", &id)?;
    let a = state.classes.assignment(id).await?;
    let my_role = role_in(&state, &p, a.course_id).await?;
    let my_runs = state.classes.runs(id, Some(p.user_id)).await?;
    let my_best =
        my_runs.iter().filter_map(|r| r.score).fold(None, |b: Option<f64>, s| Some(b.map_or(s, |b| b.max(s))));
    let max_score = a.criteria.iter().map(|c| c.points).sum();
    Ok(Json(AssignmentView { assignment: a, my_role, my_runs, my_best, max_score }))
}

/// Runs the assignment's experiment with the caller's part of the request (the fields the
/// assignment does not fix: the gains they designed, the seed ...). Scored when it ends.
#[utoipa::path(post, path = "/api/v1/assignments/{id}/runs", tag = "classes", request_body = serde_json::Value,
    params(("id" = i64, Path)),
    responses((status = 202, body = AcceptedDto, description = "Queued; scored when it ends"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not in its course"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such assignment"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "Past its due time, or the rig cannot take it now (a booked slot)"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 429, body = Problem, content_type = "application/problem+json", description = "A student's quota is used up"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Shutting down, or a storage fault"),
        (status = 507, body = Problem, content_type = "application/problem+json", description = "Insufficient storage"),
        (status = 422, body = Problem, content_type = "application/problem+json",
            description = "A field the assignment fixes has another value, or the request is invalid")))]
pub async fn submit_run(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    headers: HeaderMap,
    Path(id): Path<String>,
    ApiJson(body): ApiJson<Value>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsWrite)?;
    let id = id_of("assignment", &id)?;
    let a = state.classes.assignment(id).await?;
    let role = role_in(&state, &p, a.course_id).await?;
    if let Some(due) = a.due_at.as_deref().and_then(|d| d.parse::<jiff::Timestamp>().ok()) {
        if jiff::Timestamp::now() > due && !teaches(role) {
            return Err(ApiError::Conflict(format!("the assignment closed at {due}")));
        }
    }
    let Value::Object(mine) = body else {
        return Err(ApiError::invalid("body", "must be a JSON object: the experiment-request fields you choose"));
    };
    if mine.contains_key("owner") {
        return Err(ApiError::invalid("owner", "a run for an assignment is the caller's own; leave owner out"));
    }
    let merged =
        crate::classes::grade::fill(&a.task, &a.student_fields, &mine).map_err(|(f, r)| ApiError::invalid(f, r))?;
    let req: ExperimentRequest = serde_path_to_error::deserialize(Value::Object(merged))
        .map_err(|e| ApiError::invalid(e.path().to_string(), e.inner().to_string()))?;
    let course = state.classes.course(a.course_id).await?;
    if course.rigs.as_ref().is_some_and(|r| !r.contains(&req.rig)) {
        return Err(ApiError::invalid("rig", format!("course {} uses the rigs {:?}", course.id, course.rigs)));
    }
    let body = super::records::submit_as(&state, &p, lease_epoch(&headers)?, from(&p), req).await?;
    let run = body.id;
    state.classes.link_run(run, a.id, p.user_id).await?;
    // A short run may have ended already: score it now (scoring is idempotent).
    state.classes.grade(run).await?;
    let loc = format!("/api/v1/experiments/{}", body.id);
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, loc)], Json(body)).into_response())
}

/// The class's scores in an assignment: each student's best and every run (its course's
/// instructors).
#[utoipa::path(get, path = "/api/v1/assignments/{id}/scores", tag = "classes", params(("id" = i64, Path)),
    responses((status = 200, body = ScoresView),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not its instructor"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such assignment")))]
pub async fn scores(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<ScoresView>> {
    require(&p, Scope::ExperimentsRead)?;
    let id = id_of("assignment", &id)?;
    let a = state.classes.assignment(id).await?;
    must_teach(role_in(&state, &p, a.course_id).await?, a.course_id)?;
    let max_score = a.criteria.iter().map(|c| c.points).sum();
    Ok(Json(ScoresView {
        assignment_id: id,
        max_score,
        standings: state.classes.standings(&a).await?,
        runs: state.classes.runs(id, None).await?,
    }))
}
