//! The gain search: the gains it proposes beat the paper's on the simulated arm at the
//! largest payload (settling time and residual vibration) and pass Eq. (23) over the range.

use rt_core::analysis::eq23;
use rt_core::analysis::tune::{tune, TuneSpec};
use rt_core::experiment::ExperimentSpec;

fn spec(points: usize) -> TuneSpec {
    TuneSpec {
        base: ExperimentSpec::default(),
        kc: [0.1, 4.0],
        df: [0.2, 4.0],
        points,
        payloads: vec![0.0, 0.1, 0.2, 0.3],
        verify_payloads: vec![0.0, 0.3],
        modes: 2,
        margin: 1e-4,
        min_decay: None,
        verify: 5,
        alpha_beta: false,
    }
}

#[test]
fn tuned_gains_beat_the_papers_at_the_largest_payload_and_pass_eq23() {
    let t = spec(40);
    let r = tune(&t).unwrap();
    let g = r.best.gains;
    eprintln!(
        "best {g:?}: damping {:?} decay {} (paper {:?}, {})",
        r.best.damping, r.best.decay, r.paper.damping, r.paper.decay
    );
    for v in r.verified.iter().take(10) {
        eprintln!(
            "  {:?} score {:.3}: {:?}",
            (v.gains.kc, v.gains.df),
            v.score,
            v.metrics.iter().map(|m| (m.settling_time_s, m.residual_vibration_rms_rad)).collect::<Vec<_>>()
        );
    }
    eprintln!(
        "  paper: {:?}",
        r.paper_verified.metrics.iter().map(|m| (m.settling_time_s, m.residual_vibration_rms_rad)).collect::<Vec<_>>()
    );
    assert!(eq23::check(&g).holds && r.best.feasible);
    assert!(r.best.decay > r.paper.decay, "its slowest pole decays faster than the paper's");
    let (mine, paper) = (&r.verified[0].metrics[1], &r.paper_verified.metrics[1]);
    assert!(mine.settling_time_s.unwrap() < paper.settling_time_s.unwrap(), "{mine:?} vs {paper:?}");
    assert!(mine.residual_vibration_rms_rad < paper.residual_vibration_rms_rad, "{mine:?} vs {paper:?}");
    // The empty arm counts as much: the score is the worse payload's, each half settling and
    // half residual vibration against the paper's gains, and it is below 1 at 0 kg too.
    let per = |k: usize| {
        let (a, b) = (&r.verified[0].metrics[k], &r.paper_verified.metrics[k]);
        0.5 * (a.settling_time_s.unwrap() / b.settling_time_s.unwrap()
            + a.residual_vibration_rms_rad / b.residual_vibration_rms_rad)
    };
    assert!(
        per(0) < 1.0,
        "no worse than the paper's at 0 kg: {:?} vs {:?}",
        r.verified[0].metrics[0],
        r.paper_verified.metrics[0]
    );
    assert!(
        (r.verified[0].score - per(0).max(per(1))).abs() < 1e-12,
        "score {} vs {} {}",
        r.verified[0].score,
        per(0),
        per(1)
    );
    assert_eq!(r.damping.len(), 40);
    assert!(r.damping.iter().all(|row| row.len() == 40));
}

#[test]
fn varying_alpha_hat_and_beta_too_does_no_worse_and_keeps_eq23() {
    let plain = tune(&spec(16)).unwrap();
    let t = TuneSpec { alpha_beta: true, ..spec(16) };
    let r = tune(&t).unwrap();
    let g = r.best.gains;
    eprintln!("with alpha_hat, beta: {g:?} score {}", r.verified[0].score);
    assert!(eq23::check(&g).holds && r.best.feasible);
    assert!(r.verified[0].score <= plain.verified[0].score, "more candidates, never a worse proposal");
}
