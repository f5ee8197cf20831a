//! Assignments graded from the physics: the experiment an assignment asks for (the request
//! fields it fixes, [`fill`]), and its criteria on the run's stored metrics, each worth
//! points ([`score`]). Pure functions: the store and the LMS are `classes/mod.rs`'s.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use utoipa::ToSchema;

/// The metrics a criterion may name (those of a run's record, `metrics`).
pub const METRICS: [&str; 8] = [
    "settling_time_s",
    "overshoot_pct",
    "steady_state_error_m_rad",
    "steady_state_error_t_rad",
    "residual_vibration_rms_rad",
    "peak_gamma_c_nm",
    "peak_voltage_v",
    "saturated_s",
];

/// One criterion: the metric (its magnitude, so a steady-state error of either sign counts)
/// at most `max` and/or at least `min` earns `points`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Criterion {
    /// One of settling_time_s, overshoot_pct, steady_state_error_m_rad,
    /// steady_state_error_t_rad, residual_vibration_rms_rad, peak_gamma_c_nm, peak_voltage_v,
    /// saturated_s.
    pub metric: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    /// Points it is worth, (0, 1000].
    pub points: f64,
}

/// How one criterion went on one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CriterionResult {
    pub metric: String,
    /// The run's value (its magnitude); null when the run has none (never settled).
    pub value: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    pub met: bool,
    pub points: f64,
    pub earned: f64,
}

/// A run's score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Scored {
    pub score: f64,
    pub max_score: f64,
    pub criteria: Vec<CriterionResult>,
    /// Why the run earned nothing when it did not succeed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// Checks criteria as an instructor wrote them.
pub fn check_criteria(c: &[Criterion]) -> Result<(), (String, String)> {
    if c.is_empty() || c.len() > 20 {
        return Err(("criteria".into(), format!("must hold 1-20 criteria, got {}", c.len())));
    }
    for (i, k) in c.iter().enumerate() {
        let f = |x: &str| format!("criteria[{i}].{x}");
        if !METRICS.contains(&k.metric.as_str()) {
            return Err((f("metric"), format!("must be one of {}, got {:?}", METRICS.join(", "), k.metric)));
        }
        if k.max.is_none() && k.min.is_none() {
            return Err((f("max"), "give max, min or both".into()));
        }
        for (name, v) in [("max", k.max), ("min", k.min)] {
            if v.is_some_and(|v| !v.is_finite() || v < 0.0) {
                return Err((f(name), format!("must be a finite number >= 0, got {}", v.unwrap_or_default())));
            }
        }
        if let (Some(lo), Some(hi)) = (k.min, k.max) {
            if lo > hi {
                return Err((f("min"), format!("must be at most max ({hi}), got {lo}")));
            }
        }
        if !(k.points > 0.0 && k.points <= 1000.0) {
            return Err((f("points"), format!("must be in (0, 1000], got {}", k.points)));
        }
    }
    Ok(())
}

/// Scores a run: `metrics` as its record stores them, `succeeded` whether it ended well.
pub fn score(criteria: &[Criterion], metrics: Option<&Value>, succeeded: bool) -> Scored {
    let max_score: f64 = criteria.iter().map(|c| c.points).sum();
    let mut out = Vec::new();
    let mut total = 0.0;
    for c in criteria {
        let value = metrics.and_then(|m| m[c.metric.as_str()].as_f64()).map(f64::abs);
        let met = succeeded && value.is_some_and(|v| c.max.is_none_or(|hi| v <= hi) && c.min.is_none_or(|lo| v >= lo));
        let earned = if met { c.points } else { 0.0 };
        total += earned;
        out.push(CriterionResult {
            metric: c.metric.clone(),
            value,
            max: c.max,
            min: c.min,
            met,
            points: c.points,
            earned,
        });
    }
    Scored {
        score: total,
        max_score,
        criteria: out,
        note: (!succeeded).then(|| "the run did not succeed (failed, cancelled or aborted): no points".into()),
    }
}

/// The request fields an assignment may leave to the student.
pub const STUDENT_FIELDS: [&str; 8] =
    ["gains", "seed", "controller", "trajectory", "payload", "duration_s", "plant", "pacing"];

/// The fields a student sets by default: their design, and the noise's seed.
pub fn default_student_fields() -> Vec<String> {
    vec!["gains".into(), "seed".into()]
}

/// Checks the fields an instructor leaves to the students against the task.
pub fn check_student_fields(fields: &[String], task: &Map<String, Value>) -> Result<(), (String, String)> {
    for f in fields {
        if !STUDENT_FIELDS.contains(&f.as_str()) {
            return Err((
                "student_fields".into(),
                format!("must name fields among {}, got {f:?}", STUDENT_FIELDS.join(", ")),
            ));
        }
        if task.contains_key(f) {
            return Err((
                "student_fields".into(),
                format!("{f:?} is fixed by the task; a field is the task's or the student's"),
            ));
        }
    }
    Ok(())
}

/// The request of a run for an assignment: the task's fields, the student's (only those the
/// assignment leaves them), every other field its default. A field the student may not set
/// is refused naming the ones they may: the task cannot be changed by what it leaves out.
pub fn fill(
    task: &Map<String, Value>,
    student_fields: &[String],
    student: &Map<String, Value>,
) -> Result<Map<String, Value>, (String, String)> {
    for k in student.keys() {
        if !student_fields.iter().any(|f| f == k) {
            let yours = if student_fields.is_empty() { "none".to_string() } else { student_fields.join(", ") };
            return Err((k.clone(), format!("is the assignment's to set, not yours (you set: {yours})")));
        }
    }
    let mut out = task.clone();
    for (k, v) in student {
        out.insert(k.clone(), v.clone());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn crit(metric: &str, max: f64, points: f64) -> Criterion {
        Criterion { metric: metric.into(), max: Some(max), min: None, points }
    }

    #[test]
    fn a_run_earns_the_points_of_each_criterion_it_meets() {
        let c = vec![
            crit("settling_time_s", 1.5, 40.0),
            crit("overshoot_pct", 10.0, 30.0),
            crit("steady_state_error_t_rad", 0.01, 30.0),
        ];
        let m = json!({"settling_time_s": 1.2, "overshoot_pct": 12.5, "steady_state_error_t_rad": -0.004});
        let s = score(&c, Some(&m), true);
        assert_eq!((s.score, s.max_score), (70.0, 100.0));
        assert_eq!(
            s.criteria.iter().map(|r| r.met).collect::<Vec<_>>(),
            [true, false, true],
            "the error's magnitude counts"
        );
        // A run that never settled has no settling time: that criterion is not met.
        let s = score(
            &c,
            Some(&json!({"settling_time_s": null, "overshoot_pct": 1.0, "steady_state_error_t_rad": 0.0})),
            true,
        );
        assert_eq!((s.score, s.criteria[0].value), (60.0, None));
        let s = score(&c, Some(&m), false);
        assert_eq!(s.score, 0.0);
        assert!(s.note.is_some());
    }

    #[test]
    fn criteria_are_checked_naming_the_field() {
        assert_eq!(check_criteria(&[]).unwrap_err().0, "criteria");
        assert_eq!(check_criteria(&[crit("wobble", 1.0, 1.0)]).unwrap_err().0, "criteria[0].metric");
        assert_eq!(check_criteria(&[crit("overshoot_pct", -1.0, 1.0)]).unwrap_err().0, "criteria[0].max");
        assert_eq!(check_criteria(&[crit("overshoot_pct", 1.0, 0.0)]).unwrap_err().0, "criteria[0].points");
        let both = Criterion { min: Some(2.0), ..crit("overshoot_pct", 1.0, 1.0) };
        assert_eq!(check_criteria(&[both]).unwrap_err().0, "criteria[0].min");
        assert!(check_criteria(&[crit("overshoot_pct", 1.0, 1.0)]).is_ok());
    }

    #[test]
    fn the_student_sets_only_the_fields_the_assignment_leaves_them() {
        let task = json!({"rig": "sim", "payload": {"mass_kg": 0.1}}).as_object().unwrap().clone();
        let mine = default_student_fields();
        let st = json!({"gains": {"kc": 1.0}, "seed": 3}).as_object().unwrap().clone();
        let r = fill(&task, &mine, &st).unwrap();
        assert_eq!(
            Value::Object(r),
            json!({"rig": "sim", "gains": {"kc": 1.0}, "seed": 3, "payload": {"mass_kg": 0.1}})
        );
        // Neither a fixed field nor one the task leaves at its default (an easier trajectory).
        for body in [
            json!({"payload": {"mass_kg": 0.0}}),
            json!({"trajectory": {"kind": "bezier", "target_rad": 0.1}}),
            json!({"rig": "sim"}),
        ] {
            let (field, why) = fill(&task, &mine, body.as_object().unwrap()).unwrap_err();
            assert!(body.get(&field).is_some() && why.contains("you set: gains, seed"), "{field}: {why}");
        }
        assert!(check_student_fields(&["gains".into(), "payload".into()], &task)
            .unwrap_err()
            .1
            .contains("fixed by the task"));
        assert!(check_student_fields(&["owner".into()], &task).unwrap_err().1.contains("must name fields"));
        assert!(check_student_fields(&["trajectory".into()], &task).is_ok());
    }
}
