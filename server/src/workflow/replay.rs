//! Replay: a stored record run again from what it keeps (the request with every default,
//! the seed among them; the model and code versions), compared with its samples bit for
//! bit, sample by sample, and by digest. A simulated record (batch, realtime on a simulated
//! rig, a twin run) is deterministic for its request, so anything but "identical" is either
//! a model change (the record says which model version made it) or a fault worth a bug
//! report. The host's timing flag (OVERRUN) is not part of the comparison: it records when
//! a tick woke, not what the arm did.

use futures::StreamExt;
use rt_core::runner::run_with;
use rt_core::sample::Sample;

use super::WorkflowError;
use crate::dto::{DifferenceDto, ExperimentRequest, ReplayDto, Status};
use crate::store::blocks::{Digest, DIGEST_MASK};
use crate::store::{ExperimentRow, Store};

/// Whether `row` was made on a real arm (not replayable: the arm is not deterministic).
pub fn on_real_arm(row: &ExperimentRow, hardware_rig: bool, req: &ExperimentRequest) -> bool {
    hardware_rig && !req.twin && row.pacing == "realtime"
}

/// Replays `row`; `hardware_rig`: whether its rig is a real arm.
pub async fn replay(store: &Store, row: &ExperimentRow, hardware_rig: bool) -> Result<ReplayDto, WorkflowError> {
    let id = row.id;
    if !row.status.is_terminal() {
        return Err(WorkflowError::Unfit(format!(
            "experiment {id} is {}: replay it once it ends",
            row.status.as_str()
        )));
    }
    let req: ExperimentRequest = serde_json::from_str(&row.request).map_err(|e| {
        WorkflowError::Store(crate::store::StoreError::Corrupt { id: id.0, what: "request", detail: e.to_string() })
    })?;
    if on_real_arm(row, hardware_rig, &req) {
        return Err(WorkflowError::Unfit(format!(
            "experiment {id} ran on the real arm of rig {:?}: a physical run cannot be replayed bit for bit (its \
             digital twin can: POST /api/v1/experiments/{id}/twin)",
            row.rig
        )));
    }
    let spec = req.spec();
    // A record that ended early is replayed as far as it went.
    let n = if row.status == Status::Succeeded { spec.ticks() } else { row.sample_count };
    let replayed = tokio::task::spawn_blocking(move || {
        let mut out: Vec<Sample> = Vec::with_capacity(n as usize);
        let r = run_with(&spec, |s| {
            if (out.len() as u64) < n {
                out.push(*s);
            }
            (out.len() as u64) < n
        });
        r.map(|_| out)
    })
    .await
    .map_err(|e| WorkflowError::invalid("experiment", format!("the replay failed: {e}")))??;
    let mut digest = Digest::default();
    digest.update(&replayed);
    let digest_replayed = digest.finish();

    let mut first: Option<DifferenceDto> = None;
    let mut compared = 0u64;
    if row.samples_pruned_at.is_none() {
        let mut pages = std::pin::pin!(store.samples(id));
        let mut next = replayed.iter();
        'pages: while let Some(p) = pages.next().await {
            for s in p? {
                let Some(r) = next.next() else {
                    first = Some(DifferenceDto { seq: s.seq, field: "length".into(), stored: None, replayed: None });
                    break 'pages;
                };
                compared += 1;
                if let Some(d) = difference(&s, r) {
                    first = Some(d);
                    break 'pages;
                }
            }
        }
        if first.is_none() && compared < replayed.len() as u64 {
            first = Some(DifferenceDto { seq: compared, field: "length".into(), stored: None, replayed: None });
        }
    }
    let same_digest = row.digest.as_deref().is_none_or(|d| d == digest_replayed);
    let pruned_unknown = row.samples_pruned_at.is_some() && row.digest.is_none();
    let identical = first.is_none() && same_digest && !pruned_unknown && replayed.len() as u64 == row.sample_count;
    let model_now = rt_core::MODEL_VERSION.to_string();
    let same_model = row.model_version.as_deref() == Some(rt_core::MODEL_VERSION);
    let (verdict, detail) = match (identical, same_model) {
        (true, true) => ("identical", format!("the replay of experiment {id} gives the same {n} samples, bit for bit")),
        (true, false) => (
            "identical",
            format!(
                "the same samples, bit for bit, although the record was made with model version {} and this gateway \
                 runs {model_now}",
                row.model_version.as_deref().unwrap_or("unknown")
            ),
        ),
        (false, false) => (
            "model-changed",
            format!(
                "the record was made with model version {} and this gateway runs {model_now}: the simulation changed \
                 since, so its samples differ as expected",
                row.model_version.as_deref().unwrap_or("unknown (made before model versions were kept)")
            ),
        ),
        (false, true) if pruned_unknown => (
            "different",
            "its samples were pruned and it has no digest: nothing to compare the replay with".to_string(),
        ),
        (false, true) => (
            "different",
            "the same model version gave other samples: report this record (its request and versions are in the \
             answer)"
                .to_string(),
        ),
    };
    Ok(ReplayDto {
        experiment: id,
        verdict: verdict.into(),
        identical,
        compared,
        stored_samples: row.sample_count,
        replayed_samples: replayed.len() as u64,
        digest_stored: row.digest.clone(),
        digest_replayed,
        model_version_stored: row.model_version.clone(),
        model_version_now: model_now,
        code_version_stored: row.version.clone(),
        code_version_now: env!("CARGO_PKG_VERSION").into(),
        first_difference: first,
        detail,
    })
}

/// The first field where two samples differ, bit for bit (the timing flag aside).
fn difference(stored: &Sample, replayed: &Sample) -> Option<DifferenceDto> {
    let f = |field: &str, a: f64, b: f64| {
        (a.to_bits() != b.to_bits()).then(|| DifferenceDto {
            seq: stored.seq,
            field: field.into(),
            stored: a.is_finite().then_some(a),
            replayed: b.is_finite().then_some(b),
        })
    };
    f("t", stored.t, replayed.t)
        .or_else(|| f("seq", stored.seq as f64, replayed.seq as f64))
        .or_else(|| f("theta_t_ref", stored.theta_t_ref, replayed.theta_t_ref))
        .or_else(|| f("theta_m_ref", stored.theta_m_ref, replayed.theta_m_ref))
        .or_else(|| f("theta_m", stored.theta_m, replayed.theta_m))
        .or_else(|| f("theta_t", stored.theta_t, replayed.theta_t))
        .or_else(|| f("theta_t_est", stored.theta_t_est, replayed.theta_t_est))
        .or_else(|| f("gamma_c", stored.gamma_c, replayed.gamma_c))
        .or_else(|| f("voltage", stored.voltage, replayed.voltage))
        .or_else(|| f("flags", f64::from(stored.flags & DIGEST_MASK), f64::from(replayed.flags & DIGEST_MASK)))
}
