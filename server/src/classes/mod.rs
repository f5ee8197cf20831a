//! Classes: courses (members, the rigs they may use, a booking policy over the gateway's),
//! assignments graded from the physics ([`grade`]), and the way a score reaches the LMS's
//! gradebook. A course is made by hand (`POST /api/v1/courses`) or by the first LTI launch
//! from an LMS course; its roster comes from the LMS (Names and Role Provisioning) or by
//! hand. A run made for an assignment is scored when it ends ([`Classes::grade`], fed by the
//! job scheduler's "ended" channel, and at start for any run that ended while the gateway was
//! down), and the student's best score is posted to the LMS when the course came from one.

pub mod grade;

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use sqlx::Row;
use utoipa::ToSchema;

use crate::auth::{Accounts, Role};
use crate::domain::{ExperimentId, Status};
use crate::lti::Lti;
use crate::store::{Store, StoreError};

pub use grade::{Criterion, Scored};

#[derive(Debug, thiserror::Error)]
pub enum ClassError {
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    Db(#[from] sqlx::Error),
    #[error("{0}")]
    Store(#[from] StoreError),
}

fn invalid(field: &str, reason: impl Into<String>) -> ClassError {
    ClassError::Invalid { field: field.into(), reason: reason.into() }
}

/// Booking-policy keys a course sets for its students (the rest are the gateway's).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CoursePolicy {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_slot_s: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_slot_s: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon_days: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_upcoming: Option<u64>,
    /// Slots a student of the course may book per week.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_per_week: Option<u64>,
}

impl CoursePolicy {
    pub fn check(&self) -> Result<(), ClassError> {
        let (lo, hi) = (self.min_slot_s.unwrap_or(1), self.max_slot_s.unwrap_or(604_800));
        if lo < 1 || hi > 604_800 || lo > hi {
            return Err(invalid(
                "policy.max_slot_s",
                format!("need 1 <= min_slot_s <= max_slot_s <= 604800, got {lo} and {hi}"),
            ));
        }
        if self.horizon_days.is_some_and(|d| !(1..=366).contains(&d)) {
            return Err(invalid("policy.horizon_days", "must be in [1, 366]"));
        }
        if self.max_upcoming.is_some_and(|d| !(1..=1000).contains(&d)) {
            return Err(invalid("policy.max_upcoming", "must be in [1, 1000]"));
        }
        if self.max_per_week.is_some_and(|d| !(1..=1000).contains(&d)) {
            return Err(invalid("policy.max_per_week", "must be in [1, 1000]"));
        }
        Ok(())
    }

    /// The gateway's policy with this course's keys over it.
    pub fn over(&self, base: &crate::booking::Policy) -> crate::booking::Policy {
        crate::booking::Policy {
            min_slot_s: self.min_slot_s.unwrap_or(base.min_slot_s),
            max_slot_s: self.max_slot_s.unwrap_or(base.max_slot_s),
            horizon_days: self.horizon_days.unwrap_or(base.horizon_days),
            max_upcoming: self.max_upcoming.unwrap_or(base.max_upcoming),
            max_per_week: self.max_per_week.or(base.max_per_week),
            ..base.clone()
        }
    }
}

/// A course.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Course {
    pub id: i64,
    pub title: String,
    /// The rigs its students may use; null: every rig.
    pub rigs: Option<Vec<String>>,
    pub policy: CoursePolicy,
    /// The LMS it was launched from (a registered platform's id), if any.
    pub lti_platform: Option<i64>,
    /// Whether the LMS offers its roster (Names and Role Provisioning).
    pub roster_from_lms: bool,
    pub created_at: String,
}

/// A member of a course.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Member {
    pub name: String,
    /// "student" or "instructor" in this course.
    pub role: Role,
    /// "manual", or "lti" when the LMS put them here.
    pub source: String,
}

/// An assignment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Assignment {
    pub id: i64,
    pub course_id: i64,
    pub title: String,
    pub instructions: String,
    /// The experiment-request fields the assignment fixes (e.g. rig, trajectory, payload);
    /// the student gives the rest (the gains they designed).
    #[schema(value_type = Object)]
    pub task: serde_json::Map<String, Value>,
    pub criteria: Vec<Criterion>,
    /// The only request fields a student sets (the rest are the task's or the defaults).
    pub student_fields: Vec<String>,
    /// RFC 3339; runs are refused after it. Null: open.
    pub due_at: Option<String>,
    /// Whether the LMS has a gradebook column for it (scores are posted there).
    pub in_gradebook: bool,
    pub created_at: String,
}

/// A run made for an assignment, and its score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunScore {
    pub experiment_id: i64,
    pub user: String,
    pub status: Status,
    /// Null until the run ends.
    pub score: Option<f64>,
    pub max_score: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<Scored>,
    pub scored_at: Option<String>,
    /// When the LMS's gradebook took it; null when not posted (yet).
    pub posted_at: Option<String>,
    /// Why the LMS did not take it (it is tried again at the next score or sync).
    pub post_error: Option<String>,
    pub created_at: String,
}

/// A student's standing in an assignment: their best score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Standing {
    pub user: String,
    pub best: Option<f64>,
    pub max_score: f64,
    pub runs: u64,
    /// The run that earned the best score.
    pub best_run: Option<i64>,
}

/// The classes' store and grader.
#[derive(Debug, Clone)]
pub struct Classes {
    store: Store,
    accounts: Accounts,
    lti: Arc<Lti>,
    /// The start of links in grade comments (`public_url`); None: no link.
    public_url: Option<String>,
}

fn course_row(r: &sqlx::sqlite::SqliteRow) -> Course {
    Course {
        id: r.get("id"),
        title: r.get("title"),
        rigs: r.get::<Option<String>, _>("rigs").and_then(|s| serde_json::from_str(&s).ok()),
        policy: serde_json::from_str(r.get::<&str, _>("policy")).unwrap_or_default(),
        lti_platform: r.get("lti_platform"),
        roster_from_lms: r.get::<Option<String>, _>("nrps_url").is_some(),
        created_at: r.get("created_at"),
    }
}

fn assignment_row(r: &sqlx::sqlite::SqliteRow) -> Assignment {
    Assignment {
        id: r.get("id"),
        course_id: r.get("course_id"),
        title: r.get("title"),
        instructions: r.get("instructions"),
        task: serde_json::from_str(r.get::<&str, _>("task")).unwrap_or_default(),
        criteria: serde_json::from_str(r.get::<&str, _>("criteria")).unwrap_or_default(),
        student_fields: serde_json::from_str(r.get::<&str, _>("student_fields")).unwrap_or_default(),
        due_at: r.get("due_at"),
        in_gradebook: r.get::<Option<String>, _>("lineitem").is_some(),
        created_at: r.get("created_at"),
    }
}

const COURSE: &str = "id, title, rigs, policy, lti_platform, nrps_url, created_at";
const ASSIGNMENT: &str =
    "id, course_id, title, instructions, task, criteria, student_fields, due_at, lineitem, created_at";

/// A new course's fields.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewCourse {
    #[schema(min_length = 1, max_length = 200)]
    pub title: String,
    /// Rig ids; omit for every rig.
    #[serde(default)]
    pub rigs: Option<Vec<String>>,
    #[serde(default)]
    pub policy: CoursePolicy,
}

/// A new assignment's fields.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewAssignment {
    #[schema(min_length = 1, max_length = 200)]
    pub title: String,
    #[serde(default)]
    #[schema(max_length = 5000)]
    pub instructions: String,
    /// Experiment-request fields the assignment fixes (`rig` at least).
    #[schema(value_type = Object)]
    pub task: serde_json::Map<String, Value>,
    pub criteria: Vec<Criterion>,
    /// The request fields a student sets, among gains, seed, controller, trajectory,
    /// payload, duration_s, plant, pacing, and none the task fixes [default: gains, seed].
    #[serde(default = "grade::default_student_fields")]
    pub student_fields: Vec<String>,
    /// RFC 3339, in the future.
    #[serde(default)]
    pub due_at: Option<String>,
}

pub fn check_title(field: &str, t: &str) -> Result<(), ClassError> {
    let n = t.chars().count();
    if !(1..=200).contains(&n) || t.chars().any(char::is_control) || t.trim().is_empty() {
        return Err(invalid(field, format!("must be 1-200 printable characters, got {n}")));
    }
    Ok(())
}

impl Classes {
    pub fn new(store: Store, accounts: Accounts, lti: Arc<Lti>, public_url: Option<String>) -> Self {
        Self { store, accounts, lti, public_url }
    }

    // ---- courses --------------------------------------------------------------------

    /// Makes a course; `instructor` (its maker, when an instructor) is its first member.
    pub async fn create_course(
        &self,
        c: NewCourse,
        instructor: Option<i64>,
        rigs: &[String],
    ) -> Result<Course, ClassError> {
        check_title("title", &c.title)?;
        c.policy.check()?;
        if let Some(list) = &c.rigs {
            if list.is_empty() {
                return Err(invalid("rigs", "name at least one rig, or leave rigs out for every rig"));
            }
            if let Some(bad) = list.iter().find(|r| !rigs.contains(r)) {
                return Err(invalid("rigs", format!("no rig {bad:?}; the rigs are {rigs:?}")));
            }
        }
        let row = self
            .store
            .write_ok(move |cx| {
                let c = c.clone();
                Box::pin(async move {
                    let r = sqlx::query(&format!(
                        "INSERT INTO courses (title, rigs, policy, created_at) VALUES (?, ?, ?, ?) RETURNING {COURSE}"
                    ))
                    .bind(&c.title)
                    .bind(c.rigs.as_ref().map(|r| serde_json::to_string(r).unwrap_or_default()))
                    .bind(serde_json::to_string(&c.policy).unwrap_or_else(|_| "{}".into()))
                    .bind(crate::time::now_rfc3339())
                    .fetch_one(&mut *cx)
                    .await?;
                    let course = course_row(&r);
                    if let Some(u) = instructor {
                        sqlx::query(
                            "INSERT INTO course_members (course_id, user_id, role, added_at) VALUES (?, ?, 'instructor', ?)",
                        )
                        .bind(course.id)
                        .bind(u)
                        .bind(crate::time::now_rfc3339())
                        .execute(&mut *cx)
                        .await?;
                    }
                    Ok(course)
                })
            })
            .await?;
        Ok(row)
    }

    pub async fn course(&self, id: i64) -> Result<Course, ClassError> {
        sqlx::query(&format!("SELECT {COURSE} FROM courses WHERE id = ?"))
            .bind(id)
            .fetch_optional(self.store.reader())
            .await?
            .as_ref()
            .map(course_row)
            .ok_or_else(|| ClassError::NotFound(format!("no course {id}")))
    }

    /// The courses `user_id` is in (with their role there), or every course (admins).
    pub async fn courses(&self, user_id: Option<i64>) -> Result<Vec<(Course, Option<Role>)>, ClassError> {
        let rows = match user_id {
            Some(u) => {
                sqlx::query(&format!(
                    "SELECT {COURSE}, m.role AS my_role FROM courses c JOIN course_members m ON m.course_id = c.id \
                     WHERE m.user_id = ? ORDER BY c.id"
                ))
                .bind(u)
                .fetch_all(self.store.reader())
                .await?
            }
            None => {
                sqlx::query(&format!("SELECT {COURSE}, NULL AS my_role FROM courses ORDER BY id"))
                    .fetch_all(self.store.reader())
                    .await?
            }
        };
        Ok(rows
            .iter()
            .map(|r| (course_row(r), r.get::<Option<String>, _>("my_role").and_then(|s| Role::parse(&s))))
            .collect())
    }

    /// `user_id`'s role in course `id` (None: not a member).
    pub async fn role_in(&self, id: i64, user_id: i64) -> Result<Option<Role>, ClassError> {
        let r: Option<String> =
            sqlx::query_scalar("SELECT role FROM course_members WHERE course_id = ? AND user_id = ?")
                .bind(id)
                .bind(user_id)
                .fetch_optional(self.store.reader())
                .await?;
        Ok(r.and_then(|s| Role::parse(&s)))
    }

    pub async fn members(&self, id: i64) -> Result<Vec<Member>, ClassError> {
        let rows = sqlx::query(
            "SELECT u.name, m.role, m.source FROM course_members m JOIN users u ON u.id = m.user_id \
             WHERE m.course_id = ? ORDER BY m.role DESC, u.name",
        )
        .bind(id)
        .fetch_all(self.store.reader())
        .await?;
        Ok(rows
            .iter()
            .map(|r| Member {
                name: r.get(0),
                role: Role::parse(r.get::<&str, _>(1)).unwrap_or(Role::Student),
                source: r.get(2),
            })
            .collect())
    }

    /// Puts `user_id` in course `id` as `role` (student or instructor), or changes the role.
    pub async fn enrol(&self, id: i64, user_id: i64, role: Role, source: &str) -> Result<(), ClassError> {
        let role = if role == Role::Student { "student" } else { "instructor" };
        let source = source.to_string();
        self.store
            .write_ok(move |cx| {
                let source = source.clone();
                Box::pin(async move {
                    sqlx::query(
                        "INSERT INTO course_members (course_id, user_id, role, source, added_at) VALUES (?, ?, ?, ?, ?) \
                         ON CONFLICT (course_id, user_id) DO UPDATE SET role = excluded.role",
                    )
                    .bind(id)
                    .bind(user_id)
                    .bind(role)
                    .bind(source)
                    .bind(crate::time::now_rfc3339())
                    .execute(&mut *cx)
                    .await?;
                    Ok(())
                })
            })
            .await?;
        Ok(())
    }

    pub async fn unenrol(&self, id: i64, user_id: i64) -> Result<bool, ClassError> {
        let n = self
            .store
            .write_ok(move |cx| {
                Box::pin(async move {
                    let r = sqlx::query("DELETE FROM course_members WHERE course_id = ? AND user_id = ?")
                        .bind(id)
                        .bind(user_id)
                        .execute(&mut *cx)
                        .await?;
                    Ok(r.rows_affected())
                })
            })
            .await?;
        Ok(n > 0)
    }

    /// The course of an LMS context, made at its first launch; its service URLs and title
    /// follow the latest launch.
    pub async fn course_of_context(
        &self,
        platform: i64,
        context: &str,
        title: &str,
        nrps_url: Option<String>,
        lineitems_url: Option<String>,
    ) -> Result<i64, ClassError> {
        let (context, title) = (context.to_string(), title.chars().take(200).collect::<String>());
        let id = self
            .store
            .write_ok(move |cx| {
                let (context, title, nrps, items) =
                    (context.clone(), title.clone(), nrps_url.clone(), lineitems_url.clone());
                Box::pin(async move {
                    let id: i64 = sqlx::query_scalar(
                        "INSERT INTO courses (title, lti_platform, lti_context, nrps_url, lineitems_url, created_at) \
                         VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT (lti_platform, lti_context) DO UPDATE SET \
                         title = excluded.title, nrps_url = COALESCE(excluded.nrps_url, nrps_url), \
                         lineitems_url = COALESCE(excluded.lineitems_url, lineitems_url) RETURNING id",
                    )
                    .bind(&title)
                    .bind(platform)
                    .bind(&context)
                    .bind(nrps)
                    .bind(items)
                    .bind(crate::time::now_rfc3339())
                    .fetch_one(&mut *cx)
                    .await?;
                    Ok(id)
                })
            })
            .await?;
        Ok(id)
    }

    /// The course's LMS and roster URL, if it came from one.
    pub async fn lms_of(&self, id: i64) -> Result<Option<(i64, Option<String>)>, ClassError> {
        let r: Option<(Option<i64>, Option<String>)> =
            sqlx::query_as("SELECT lti_platform, nrps_url FROM courses WHERE id = ?")
                .bind(id)
                .fetch_optional(self.store.reader())
                .await?;
        Ok(r.and_then(|(p, u)| p.map(|p| (p, u))))
    }

    /// Brings the course's roster from its LMS: every active member enrolled (their account
    /// made at the first sight), members the LMS put here and no longer lists taken out.
    /// Returns (enrolled, removed).
    pub async fn sync_roster(&self, id: i64) -> Result<(u64, u64), ClassError> {
        let Some((platform, Some(url))) = self.lms_of(id).await? else {
            return Err(ClassError::Conflict(
                "this course has no roster service: launch it from its LMS course first (with Names and Role \
                 Provisioning on)"
                    .into(),
            ));
        };
        let p = self
            .lti
            .platform(platform)
            .await
            .map_err(|e| ClassError::Conflict(e.to_string()))?
            .ok_or_else(|| ClassError::Conflict("the course's LMS was unregistered".into()))?;
        let members = self.lti.roster(&p, &url).await.map_err(|e| ClassError::Conflict(e.to_string()))?;
        let mut seen = Vec::new();
        for m in members.iter().filter(|m| m.active) {
            let x = crate::auth::identity::External {
                issuer: p.issuer.clone(),
                subject: m.subject.clone(),
                names: m.names.clone(),
                email: m.email.clone(),
                role: m.role,
                rule: crate::auth::identity::RoleRule::Course,
            };
            let (uid, _) = self.accounts.external_user(&x).await.map_err(|e| ClassError::Conflict(e.to_string()))?;
            self.enrol(id, uid, m.role, "lti").await?;
            seen.push(uid);
        }
        let theirs: Vec<i64> =
            sqlx::query_scalar("SELECT user_id FROM course_members WHERE course_id = ? AND source = 'lti'")
                .bind(id)
                .fetch_all(self.store.reader())
                .await?;
        let mut removed = 0;
        for u in theirs.into_iter().filter(|u| !seen.contains(u)) {
            if self.unenrol(id, u).await? {
                removed += 1;
            }
        }
        Ok((seen.len() as u64, removed))
    }

    // ---- assignments ----------------------------------------------------------------

    pub async fn create_assignment(
        &self,
        course_id: i64,
        a: NewAssignment,
        rigs: &[String],
    ) -> Result<Assignment, ClassError> {
        check_title("title", &a.title)?;
        if a.instructions.chars().count() > 5000 {
            return Err(invalid("instructions", "must be at most 5000 characters"));
        }
        grade::check_criteria(&a.criteria).map_err(|(f, r)| invalid(&f, r))?;
        // The task must make a valid request by itself (the student's part is the rest).
        match a.task.get("rig").and_then(Value::as_str) {
            Some(r) if rigs.iter().any(|x| x == r) => {}
            Some(r) => return Err(invalid("task.rig", format!("no rig {r:?}; the rigs are {rigs:?}"))),
            None => return Err(invalid("task.rig", "the task must name the rig the experiment runs on")),
        }
        for k in ["owner", "allow_unstable"] {
            if a.task.contains_key(k) {
                return Err(invalid(&format!("task.{k}"), "an assignment cannot fix this field"));
            }
        }
        grade::check_student_fields(&a.student_fields, &a.task).map_err(|(f, r)| invalid(&f, r))?;
        // The task alone (the student's fields at their defaults) must be a request the
        // gateway takes: a value out of range is the instructor's to fix, not the students'.
        let req = serde_path_to_error::deserialize::<_, crate::dto::ExperimentRequest>(Value::Object(a.task.clone()))
            .map_err(|e| invalid(&format!("task.{}", e.path()), e.inner().to_string()))?;
        if let Err(e) = req.spec().validate() {
            return Err(invalid(&format!("task.{}", e.field), e.reason));
        }
        let due = match &a.due_at {
            Some(d) => {
                let t = d
                    .parse::<jiff::Timestamp>()
                    .map_err(|e| invalid("due_at", format!("must be RFC 3339 (2027-01-31T23:59:00Z): {e}")))?;
                if t <= jiff::Timestamp::now() {
                    return Err(invalid("due_at", format!("must be in the future, got {t}")));
                }
                Some(t.to_string())
            }
            None => None,
        };
        let row = self
            .store
            .write_ok(move |cx| {
                let (a, due) = (a.clone(), due.clone());
                Box::pin(async move {
                    let r = sqlx::query(&format!(
                        "INSERT INTO assignments (course_id, title, instructions, task, criteria, student_fields, due_at, \
                         created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?) RETURNING {ASSIGNMENT}"
                    ))
                    .bind(course_id)
                    .bind(&a.title)
                    .bind(&a.instructions)
                    .bind(Value::Object(a.task.clone()).to_string())
                    .bind(serde_json::to_string(&a.criteria).unwrap_or_default())
                    .bind(serde_json::to_string(&a.student_fields).unwrap_or_default())
                    .bind(due)
                    .bind(crate::time::now_rfc3339())
                    .fetch_one(&mut *cx)
                    .await?;
                    Ok(assignment_row(&r))
                })
            })
            .await?;
        Ok(row)
    }

    pub async fn assignments(&self, course_id: i64) -> Result<Vec<Assignment>, ClassError> {
        let rows = sqlx::query(&format!("SELECT {ASSIGNMENT} FROM assignments WHERE course_id = ? ORDER BY id"))
            .bind(course_id)
            .fetch_all(self.store.reader())
            .await?;
        Ok(rows.iter().map(assignment_row).collect())
    }

    pub async fn assignment(&self, id: i64) -> Result<Assignment, ClassError> {
        sqlx::query(&format!("SELECT {ASSIGNMENT} FROM assignments WHERE id = ?"))
            .bind(id)
            .fetch_optional(self.store.reader())
            .await?
            .as_ref()
            .map(assignment_row)
            .ok_or_else(|| ClassError::NotFound(format!("no assignment {id}")))
    }

    /// The LMS's gradebook column of an assignment (told by a launch of its link).
    pub async fn set_lineitem(&self, id: i64, lineitem: &str) -> Result<(), ClassError> {
        let l = lineitem.to_string();
        self.store
            .write_ok(move |cx| {
                let l = l.clone();
                Box::pin(async move {
                    sqlx::query("UPDATE assignments SET lineitem = ? WHERE id = ?")
                        .bind(l)
                        .bind(id)
                        .execute(&mut *cx)
                        .await?;
                    Ok(())
                })
            })
            .await?;
        Ok(())
    }

    /// Links a new run to an assignment (made for it, by `user_id`).
    pub async fn link_run(&self, experiment: ExperimentId, assignment: i64, user_id: i64) -> Result<(), ClassError> {
        self.store
            .write_ok(move |cx| {
                Box::pin(async move {
                    sqlx::query(
                        "INSERT OR IGNORE INTO assignment_runs (experiment_id, assignment_id, user_id, created_at) \
                         VALUES (?, ?, ?, ?)",
                    )
                    .bind(experiment)
                    .bind(assignment)
                    .bind(user_id)
                    .bind(crate::time::now_rfc3339())
                    .execute(&mut *cx)
                    .await?;
                    Ok(())
                })
            })
            .await?;
        Ok(())
    }

    /// The runs of an assignment (of one user, or all), newest first.
    pub async fn runs(&self, assignment: i64, user_id: Option<i64>) -> Result<Vec<RunScore>, ClassError> {
        let rows = sqlx::query(
            "SELECT r.experiment_id, u.name, e.status, r.score, r.max_score, r.detail, r.scored_at, r.posted_at, \
             r.post_error, r.created_at FROM assignment_runs r JOIN users u ON u.id = r.user_id \
             JOIN experiments e ON e.id = r.experiment_id \
             WHERE r.assignment_id = ? AND (? IS NULL OR r.user_id = ?) ORDER BY r.experiment_id DESC",
        )
        .bind(assignment)
        .bind(user_id)
        .bind(user_id)
        .fetch_all(self.store.reader())
        .await?;
        Ok(rows
            .iter()
            .map(|r| RunScore {
                experiment_id: r.get(0),
                user: r.get(1),
                status: r.get::<&str, _>(2).parse().unwrap_or(Status::Aborted),
                score: r.get(3),
                max_score: r.get(4),
                detail: r.get::<Option<String>, _>(5).and_then(|d| serde_json::from_str(&d).ok()),
                scored_at: r.get(6),
                posted_at: r.get(7),
                post_error: r.get(8),
                created_at: r.get(9),
            })
            .collect())
    }

    /// Each student's best score in an assignment (every student of the course is listed).
    pub async fn standings(&self, a: &Assignment) -> Result<Vec<Standing>, ClassError> {
        let max_score: f64 = a.criteria.iter().map(|c| c.points).sum();
        let rows = sqlx::query(
            "SELECT u.name, (SELECT MAX(r.score) FROM assignment_runs r WHERE r.assignment_id = ? AND r.user_id = u.id), \
             (SELECT COUNT(*) FROM assignment_runs r WHERE r.assignment_id = ? AND r.user_id = u.id), \
             (SELECT r.experiment_id FROM assignment_runs r WHERE r.assignment_id = ? AND r.user_id = u.id \
              AND r.score IS NOT NULL ORDER BY r.score DESC, r.experiment_id LIMIT 1) \
             FROM course_members m JOIN users u ON u.id = m.user_id WHERE m.course_id = ? AND m.role = 'student' \
             ORDER BY u.name",
        )
        .bind(a.id)
        .bind(a.id)
        .bind(a.id)
        .bind(a.course_id)
        .fetch_all(self.store.reader())
        .await?;
        Ok(rows
            .iter()
            .map(|r| Standing {
                user: r.get(0),
                best: r.get(1),
                runs: r.get::<i64, _>(2) as u64,
                best_run: r.get(3),
                max_score,
            })
            .collect())
    }

    // ---- grading --------------------------------------------------------------------

    /// Scores the run `id` if it was made for an assignment and has ended (idempotent: a
    /// scored run is left as it is), then posts the student's best to the LMS.
    pub async fn grade(&self, id: ExperimentId) -> Result<(), ClassError> {
        let Some(r) = sqlx::query(
            "SELECT r.assignment_id, r.user_id, r.score IS NOT NULL, e.status, e.metrics FROM assignment_runs r \
             JOIN experiments e ON e.id = r.experiment_id WHERE r.experiment_id = ?",
        )
        .bind(id)
        .fetch_optional(self.store.reader())
        .await?
        else {
            return Ok(());
        };
        let (assignment, user_id, scored): (i64, i64, bool) = (r.get(0), r.get(1), r.get(2));
        let status: Status = r.get::<&str, _>(3).parse().unwrap_or(Status::Aborted);
        if scored || !status.is_terminal() {
            return Ok(());
        }
        let metrics: Option<Value> = r.get::<Option<String>, _>(4).and_then(|m| serde_json::from_str(&m).ok());
        let a = self.assignment(assignment).await?;
        let s = grade::score(&a.criteria, metrics.as_ref(), status == Status::Succeeded);
        let detail = serde_json::to_string(&s).unwrap_or_default();
        let (score, max) = (s.score, s.max_score);
        let took = self
            .store
            .write_ok(move |cx| {
                let detail = detail.clone();
                Box::pin(async move {
                    let r = sqlx::query(
                        "UPDATE assignment_runs SET score = ?, max_score = ?, detail = ?, scored_at = ? \
                         WHERE experiment_id = ? AND score IS NULL",
                    )
                    .bind(score)
                    .bind(max)
                    .bind(detail)
                    .bind(crate::time::now_rfc3339())
                    .bind(id)
                    .execute(&mut *cx)
                    .await?;
                    Ok(r.rows_affected())
                })
            })
            .await?;
        // Two graders may race for one run (the run's submission scores a run that ended at
        // once, the scheduler's "ended" channel too): the one whose write scored it posts.
        if took == 1 {
            self.post_best(&a, user_id).await;
        }
        Ok(())
    }

    /// Posts `user_id`'s best score in `a` to the LMS (when the course and the assignment
    /// have one); records on the run whether it went.
    pub async fn post_best(&self, a: &Assignment, user_id: i64) {
        let result = self.try_post_best(a, user_id).await;
        let Ok(Some((run, outcome))) = result.map_err(|e| tracing::warn!(error = %e, "grade passback")) else { return };
        let what = match &outcome {
            Ok(()) => format!("run {run} posted"),
            Err(e) => format!("run {run} not posted: {e}"),
        };
        self.accounts.audit("grader", "grade.post", Some(&format!("assignment {}", a.id)), None, Some(&what)).await;
        let (posted, err) = match outcome {
            Ok(()) => (Some(crate::time::now_rfc3339()), None),
            Err(e) => (None, Some(e)),
        };
        let _ = self
            .store
            .write_ok(move |cx| {
                let (posted, err) = (posted.clone(), err.clone());
                Box::pin(async move {
                    sqlx::query("UPDATE assignment_runs SET posted_at = COALESCE(?, posted_at), post_error = ? WHERE experiment_id = ?")
                        .bind(posted)
                        .bind(err)
                        .bind(run)
                        .execute(&mut *cx)
                        .await?;
                    Ok(())
                })
            })
            .await;
    }

    async fn try_post_best(
        &self,
        a: &Assignment,
        user_id: i64,
    ) -> Result<Option<(i64, Result<(), String>)>, ClassError> {
        let lineitem: Option<String> = sqlx::query_scalar("SELECT lineitem FROM assignments WHERE id = ?")
            .bind(a.id)
            .fetch_one(self.store.reader())
            .await?;
        let Some(lineitem) = lineitem else { return Ok(None) };
        let Some((platform, _)) = self.lms_of(a.course_id).await? else { return Ok(None) };
        let best: Option<(i64, f64, f64)> = sqlx::query_as(
            "SELECT experiment_id, score, max_score FROM assignment_runs WHERE assignment_id = ? AND user_id = ? \
             AND score IS NOT NULL ORDER BY score DESC, experiment_id LIMIT 1",
        )
        .bind(a.id)
        .bind(user_id)
        .fetch_optional(self.store.reader())
        .await?;
        let Some((run, given, maximum)) = best else { return Ok(None) };
        let Some(p) = self.lti.platform(platform).await.ok().flatten() else {
            return Ok(Some((run, Err("the course's LMS was unregistered".into()))));
        };
        let Some(sub) = self.accounts.subject_at(user_id, &p.issuer).await.ok().flatten() else {
            return Ok(Some((run, Err("the student has never come from this LMS (no LMS id to post to)".into()))));
        };
        let link = self.public_url.as_ref().map(|u| format!(" {u}/#/experiments/{run}")).unwrap_or_default();
        let s = crate::lti::services::Score {
            user_subject: sub,
            given,
            maximum,
            comment: format!("{}: run {run} scored {given} of {maximum}.{link}", a.title),
        };
        Ok(Some((run, self.lti.post_score(&p, &lineitem, &s).await.map_err(|e| e.to_string()))))
    }

    /// Scores every run that ended unscored (the gateway was down when it ended) and posts
    /// again the scores the LMS did not take.
    pub async fn catch_up(&self) -> Result<u64, ClassError> {
        let ids: Vec<i64> = sqlx::query_scalar(
            "SELECT r.experiment_id FROM assignment_runs r JOIN experiments e ON e.id = r.experiment_id \
             WHERE r.score IS NULL AND e.status NOT IN ('queued', 'running')",
        )
        .fetch_all(self.store.reader())
        .await?;
        for id in &ids {
            self.grade(ExperimentId(*id)).await?;
        }
        let failed: Vec<(i64, i64)> =
            sqlx::query_as("SELECT DISTINCT assignment_id, user_id FROM assignment_runs WHERE post_error IS NOT NULL")
                .fetch_all(self.store.reader())
                .await?;
        for (a, u) in failed {
            if let Ok(a) = self.assignment(a).await {
                self.post_best(&a, u).await;
            }
        }
        Ok(ids.len() as u64)
    }

    /// Grades runs as the scheduler says they end (until the channel closes).
    pub async fn grader(self, mut ended: tokio::sync::mpsc::UnboundedReceiver<ExperimentId>) {
        if let Err(e) = self.catch_up().await {
            tracing::warn!(error = %e, "grading the runs that ended while the gateway was down");
        }
        while let Some(id) = ended.recv().await {
            if let Err(e) = self.grade(id).await {
                tracing::warn!(experiment = %id, error = %e, "grading a run");
            }
        }
    }

    /// The course a booking was made under, if any.
    pub async fn course_of_booking(&self, booking: i64) -> Result<Option<Course>, ClassError> {
        let id: Option<Option<i64>> = sqlx::query_scalar("SELECT course_id FROM bookings WHERE id = ?")
            .bind(booking)
            .fetch_optional(self.store.reader())
            .await?;
        match id.flatten() {
            Some(c) => Ok(self.course(c).await.ok()),
            None => Ok(None),
        }
    }

    /// The course of a booking: the one named, else the student's only course (None when
    /// they are in none). A student in several must name one.
    pub async fn booking_course(&self, user_id: i64, named: Option<i64>) -> Result<Option<Course>, ClassError> {
        if let Some(id) = named {
            let c = self.course(id).await.map_err(|_| invalid("course", format!("no course {id}")))?;
            if self.role_in(id, user_id).await?.is_none() {
                return Err(invalid("course", format!("the holder is not in course {id}")));
            }
            return Ok(Some(c));
        }
        let mine = self.courses(Some(user_id)).await?;
        let students: Vec<&Course> = mine.iter().filter(|(_, r)| *r == Some(Role::Student)).map(|(c, _)| c).collect();
        match students.as_slice() {
            [] => Ok(None),
            [c] => Ok(Some((*c).clone())),
            many => Err(invalid(
                "course",
                format!(
                    "you are in several courses ({}); name the one this booking is for",
                    many.iter().map(|c| format!("{} {:?}", c.id, c.title)).collect::<Vec<_>>().join(", ")
                ),
            )),
        }
    }
}
