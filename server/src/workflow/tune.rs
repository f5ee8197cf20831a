//! The gain search of `POST /api/v1/analysis/tune`: the request checked and turned into an
//! rt-core `TuneSpec`, the search run on a blocking thread, and its result with each
//! candidate's predicted attenuation per mode (Fig. 6) as the answer.

use rt_core::analysis::frf::model_frf;
use rt_core::analysis::tune::{tune as search, Evaluated, TuneSpec, Verified};
use rt_core::experiment::ExperimentSpec;
use rt_core::model::ModalModel;
use rt_core::params::{Payload, MAX_PAYLOAD_KG};

use super::WorkflowError;
use crate::dto::{TuneCandidateDto, TuneDto, TuneMapDto, TuneMetricsDto, TuneRequest, TuneRunDto};

/// What the search maximises, as the answer says.
pub const OBJECTIVE: &str = "the smallest damping ratio of the first `modes` modes over the payloads, with Eq. (23) \
                             holding, every pole within |z| <= 1 - margin and none decaying slower than min_decay \
                             (default: the base gains' slowest pole); the best `verify` points by damping and the \
                             best `verify` by decay rate are then simulated (the paper's trajectory at the lightest \
                             and heaviest payload) and the one with the best worst-case settling time and residual \
                             vibration, relative to the base gains, is proposed. Its damping ratio can be lower than \
                             the base gains' while it settles sooner: settling follows the slowest pole's decay rate \
                             (zeta omega, `decay_per_s`), not zeta alone";

fn spec_of(r: &TuneRequest) -> Result<TuneSpec, WorkflowError> {
    let ends = |field: &str, a: Option<f64>, b: Option<f64>, def: [f64; 2], lo_ok: &dyn Fn(f64) -> bool, what: &str| {
        let (a, b) = (a.unwrap_or(def[0]), b.unwrap_or(def[1]));
        for (f, v) in [(format!("{field}_min"), a), (format!("{field}_max"), b)] {
            if !(v.is_finite() && lo_ok(v)) {
                return Err(WorkflowError::invalid(f, format!("must be in {what}, got {v}")));
            }
        }
        Ok([a.min(b), a.max(b)])
    };
    let range = ends(
        "payload",
        r.payload_min_kg,
        r.payload_max_kg,
        [crate::dto::defaults::tune_payload_min_kg(), crate::dto::defaults::tune_payload_max_kg()],
        &|v| (0.0..=MAX_PAYLOAD_KG).contains(&v),
        "[0, 0.3] kg",
    )
    .map_err(|e| match e {
        WorkflowError::Invalid { field, reason } => WorkflowError::Invalid { field: format!("{field}_kg"), reason },
        e => e,
    })?;
    let positive = |v: f64| v > 0.0 && v <= 100.0;
    let kc = ends(
        "kc",
        r.kc_min,
        r.kc_max,
        [crate::dto::defaults::tune_kc_min(), crate::dto::defaults::tune_kc_max()],
        &positive,
        "(0, 100]",
    )?;
    let df = ends(
        "df",
        r.df_min,
        r.df_max,
        [crate::dto::defaults::tune_df_min(), crate::dto::defaults::tune_df_max()],
        &positive,
        "(0, 100]",
    )?;
    let n = r.payloads.unwrap_or_else(crate::dto::defaults::tune_payloads) as usize;
    if !(1..=16).contains(&n) {
        return Err(WorkflowError::invalid("payloads", format!("must be an integer in [1, 16], got {n}")));
    }
    let payloads: Vec<f64> = (0..n)
        .map(|i| if n == 1 { range[1] } else { range[0] + (range[1] - range[0]) * i as f64 / (n - 1) as f64 })
        .collect();
    let verify_payloads = if range[0] == range[1] { vec![range[0]] } else { vec![range[0], range[1]] };
    if let Some(d) = r.min_decay_per_s {
        if !(d.is_finite() && (0.0..=1000.0).contains(&d)) {
            return Err(WorkflowError::invalid("min_decay_per_s", format!("must be in [0, 1000] 1/s, got {d}")));
        }
    }
    let base = ExperimentSpec { gains: r.gains.into(), plant: (&r.plant).into(), ..ExperimentSpec::default() };
    base.gains.validate()?;
    let t = TuneSpec {
        base,
        kc,
        df,
        points: r.points.unwrap_or_else(crate::dto::defaults::tune_points) as usize,
        payloads,
        verify_payloads,
        modes: r.modes.unwrap_or_else(crate::dto::defaults::tune_modes) as usize,
        margin: r.margin.unwrap_or_else(crate::dto::defaults::tune_margin),
        min_decay: r.min_decay_per_s,
        verify: r.verify.unwrap_or_else(crate::dto::defaults::tune_verify) as usize,
        alpha_beta: r.tune_alpha_beta,
    };
    rt_core::analysis::tune::validate(&t)?;
    Ok(t)
}

fn candidate(t: &TuneSpec, e: &Evaluated) -> TuneCandidateDto {
    let attenuation_db = t
        .verify_payloads
        .iter()
        .map(|&m| {
            let model = ModalModel::new(
                t.base.plant,
                &t.base.arm,
                &t.base.sensors,
                &Payload { mass_kg: m, inertia_kgm2: t.base.payload.inertia_kgm2 },
            );
            model_frf(&model, t.base.controller, &e.gains, &t.base.design, t.base.arm.nk(), 0.1, 50.0, 400)
                .map(|f| f.attenuation_db.into_iter().take(t.modes).collect())
                .unwrap_or_default()
        })
        .collect();
    TuneCandidateDto {
        gains: e.gains.into(),
        min_damping: e.damping,
        damping: e.per_payload.clone(),
        decay_per_s: e.decay,
        max_z_abs: e.max_z_abs,
        eq23_holds: e.eq23,
        feasible: e.feasible,
        attenuation_db,
    }
}

fn run(t: &TuneSpec, v: &Verified) -> TuneRunDto {
    TuneRunDto {
        kc: v.gains.kc,
        df: v.gains.df,
        score: v.score.is_finite().then_some(v.score),
        runs: t
            .verify_payloads
            .iter()
            .zip(&v.metrics)
            .map(|(&m, x)| TuneMetricsDto {
                payload_kg: m,
                settling_time_s: x.settling_time_s,
                residual_vibration_rms_rad: x.residual_vibration_rms_rad,
                overshoot_pct: x.overshoot_pct,
            })
            .collect(),
    }
}

/// Runs the search of `r`.
pub async fn tune(r: &TuneRequest) -> Result<TuneDto, WorkflowError> {
    let t = spec_of(r)?;
    let plant = r.plant.clone();
    tokio::task::spawn_blocking(move || {
        let t0 = std::time::Instant::now();
        let res = search(&t)?;
        Ok(TuneDto {
            plant,
            payloads_kg: t.payloads.clone(),
            verify_payloads_kg: t.verify_payloads.clone(),
            modes: t.modes as u32,
            objective: OBJECTIVE.into(),
            best: candidate(&t, &res.best),
            base: candidate(&t, &res.paper),
            verification: res.verified.iter().map(|v| run(&t, v)).collect(),
            base_verification: run(&t, &res.paper_verified),
            map: TuneMapDto { kc: res.kc, df: res.df, damping: res.damping },
            elapsed_s: t0.elapsed().as_secs_f64(),
        })
    })
    .await
    .map_err(|e| WorkflowError::invalid("points", format!("the search failed: {e}")))?
    .map_err(|e: rt_core::error::ParamError| match e.field.as_str() {
        // No feasible point: a fact about the grid and the plant, not a malformed field.
        "kc" if e.reason.starts_with("no gain pair") => WorkflowError::Unfit(e.reason),
        _ => e.into(),
    })
}
