//! The paper's own numbers, reproduced by rt-core (issue: "the flexible arm and the paper's
//! two-loop controller, reproduced"). Each test names the equation or section it checks.

use rt_core::analysis::{closed_loop, eq23, frf, modes, welch};
use rt_core::controller::{eq14, ControllerKind, DesignModel, Gains};
use rt_core::experiment::ExperimentSpec;
use rt_core::model::ModalModel;
use rt_core::params::{ArmParams, Payload, PlantPreset, SensorParams, EQ24_OMEGA_SQ, TS};
use rt_core::runner::{run_experiment, ExperimentRun};
use rt_core::trajectory::TrajectorySpec;

fn model(preset: PlantPreset, m: f64) -> ModalModel {
    ModalModel::new(preset, &ArmParams::default(), &SensorParams::default(), &Payload::new(m))
}

fn paper_run(controller: ControllerKind, m: f64) -> ExperimentRun {
    // Sec. V: 4th-order Bezier, 0.5 rad in 1 s; an 8 s record.
    let spec = ExperimentSpec { controller, payload: Payload::new(m), duration_s: 8.0, ..ExperimentSpec::default() };
    run_experiment(&spec).expect("valid experiment")
}

#[test]
fn eq14_gains_with_table1() {
    let (kp, kv) = eq14(&DesignModel::default(), 0.01);
    assert!((kp - 1000.0 / 3.0).abs() < 1e-9, "Kp {kp}");
    assert!((kv - 20.0 / 3.0).abs() < 1e-9, "Kv {kv}");
}

#[test]
fn table1_arm_frequencies_match_eq24_and_fall_with_payload() {
    let m0 = modes(&model(PlantPreset::Table1, 0.0));
    for (i, w2) in EQ24_OMEGA_SQ.iter().enumerate() {
        let f = w2.sqrt() / std::f64::consts::TAU;
        assert!((m0[i].frequency_hz - f).abs() / f < 0.03, "mode {}: {} vs {f}", i + 1, m0[i].frequency_hz);
    }
    let m3 = modes(&model(PlantPreset::Table1, 0.3));
    assert!(m3[0].frequency_hz < 0.6 * m0[0].frequency_hz, "0.3 kg lowers mode 1 a lot");
    for (a, b) in m3.iter().zip(&m0) {
        assert!(a.frequency_hz < b.frequency_hz);
    }
}

#[test]
fn eq23_interval_for_the_papers_values() {
    let v = eq23::check(&Gains::default());
    let (lo, hi) = v.alpha_interval.expect("an interval");
    assert!(v.holds);
    assert!((lo - 0.0012).abs() < 5e-5 && (hi - 0.056).abs() < 5e-4, "({lo}, {hi})");
}

#[test]
fn modes_1_and_2_attenuated_by_10db_and_dc_gains() {
    let g = Gains::default();
    let d = DesignModel::default();
    let nk = ArmParams::default().nk();
    for preset in [PlantPreset::Table1, PlantPreset::Eq24] {
        for m in [0.0, 0.3] {
            let md = model(preset, m);
            let irc = frf::model_frf(&md, ControllerKind::Irc, &g, &d, nk, 0.1, 50.0, 200).unwrap();
            assert!(
                irc.attenuation_db[0] >= 10.0 && irc.attenuation_db[1] >= 10.0,
                "{preset:?} {m}: {:?}",
                irc.attenuation_db
            );
            assert!((irc.tip_dc_gain - 1.0).abs() < 1e-6, "irc DC gain {}", irc.tip_dc_gain);
            let classic = frf::model_frf(&md, ControllerKind::IrcClassic, &g, &d, nk, 0.1, 50.0, 20).unwrap();
            assert!(classic.tip_dc_gain.abs() < 1e-4, "irc-classic DC gain {}", classic.tip_dc_gain);
            // pd adds no damping: nothing is attenuated.
            let pd = frf::model_frf(&md, ControllerKind::Pd, &g, &d, nk, 0.1, 50.0, 20).unwrap();
            assert!(pd.attenuation_db.iter().all(|a| a.abs() < 0.01), "{:?}", pd.attenuation_db);
        }
    }
}

#[test]
fn closed_loop_is_stable_over_the_payload_range_and_a_bad_design_is_not() {
    let arm = ArmParams::default();
    let s = SensorParams::default();
    let payloads = [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3];
    let sweep = |g: &Gains, p: &[f64]| {
        closed_loop::sweep(PlantPreset::Table1, &arm, &s, 0.0, ControllerKind::Irc, g, &DesignModel::default(), p)
    };
    let sw = sweep(&Gains::default(), &payloads).unwrap();
    assert_eq!(sw.len(), 7);
    assert!(sw.iter().all(|v| v.stable && v.max_z_abs < 1.0), "{sw:?}");
    // Every pole in the left half plane.
    assert!(sw.iter().flat_map(|v| &v.poles).all(|p| p.re < 0.0));
    // A PD gain far beyond what 2 ms sampling allows is unstable.
    let hot = Gains { kp: Some(9000.0), kv: Some(200.0), ..Gains::default() };
    let sw = sweep(&hot, &[0.0]).unwrap();
    assert!(!sw[0].stable && sw[0].max_z_abs > 1.0);
    // Payload outside the rig's range is a typed error.
    let e = sweep(&Gains::default(), &[0.4]).unwrap_err();
    assert_eq!(e.field, "payload.mass_kg");
}

#[test]
fn sec5_time_response_irc_damps_what_pd_leaves_ringing() {
    let mut settle = Vec::new();
    for m in [0.0, 0.3] {
        let pd = paper_run(ControllerKind::Pd, m);
        let irc = paper_run(ControllerKind::Irc, m);
        let (p, i) = (pd.metrics, irc.metrics);
        assert!(
            i.residual_vibration_rms_rad * 10.0 <= p.residual_vibration_rms_rad,
            "M_P {m}: irc residual {} vs pd {}",
            i.residual_vibration_rms_rad,
            p.residual_vibration_rms_rad
        );
        assert_eq!(p.settling_time_s, None, "pd never settles the tip within 8 s (M_P {m})");
        let ts = i.settling_time_s.expect("irc settles");
        settle.push(ts);
        // Steady-state error of the order of the paper's 0.02 % of 0.5 rad (1e-4 rad).
        for e in [i.steady_state_error_m_rad, i.steady_state_error_t_rad] {
            assert!(e.abs() < 5e-4, "M_P {m}: steady-state error {e} rad");
        }
        // The inner loop alone stops the joint where Coulomb friction balances the PD
        // stiffness: error = Gamma_f / (n K Kp).
        let arm = ArmParams::default();
        let band = arm.coulomb_nm / (arm.nk() * 1000.0 / 3.0);
        assert!(
            (p.steady_state_error_m_rad.abs() - band).abs() < 0.3 * band,
            "{} vs {band}",
            p.steady_state_error_m_rad
        );
        // The observer follows the true tip.
        let obs = i.observer_error_rms_rad.unwrap();
        assert!(obs < 1e-3, "observer RMS error {obs}");
        assert!(i.peak_voltage_v <= 10.0 && i.saturated_s == 0.0);
    }
    assert!(settle[1] > settle[0], "settling slower at 0.3 kg: {settle:?}");
}

#[test]
fn same_seed_same_samples_bit_for_bit() {
    let spec = ExperimentSpec { seed: 42, duration_s: 2.0, ..ExperimentSpec::default() };
    let a = run_experiment(&spec).unwrap();
    let b = run_experiment(&spec).unwrap();
    assert_eq!(a.samples.len(), 1000);
    let bits = |r: &ExperimentRun| -> Vec<u64> {
        r.samples
            .iter()
            .flat_map(|s| {
                [s.t, s.theta_m, s.theta_t, s.theta_t_est, s.gamma_c, s.voltage, s.theta_m_ref].map(f64::to_bits)
            })
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    let c = run_experiment(&ExperimentSpec { seed: 43, ..spec }).unwrap();
    assert_ne!(bits(&a), bits(&c), "the seed drives the sensor noise");
    assert!(a.samples.iter().enumerate().all(|(k, s)| s.seq == k as u64 && s.t == k as f64 * TS));
}

#[test]
fn bad_parameters_are_typed_errors() {
    let ok = ExperimentSpec::default();
    let cases: Vec<(ExperimentSpec, &str)> = vec![
        (ExperimentSpec { payload: Payload::new(-0.1), ..ok.clone() }, "payload.mass_kg"),
        (ExperimentSpec { payload: Payload::new(0.31), ..ok.clone() }, "payload.mass_kg"),
        (ExperimentSpec { payload: Payload::new(f64::NAN), ..ok.clone() }, "payload.mass_kg"),
        (ExperimentSpec { gains: Gains { alpha: 0.0, ..Gains::default() }, ..ok.clone() }, "gains.alpha"),
        (ExperimentSpec { gains: Gains { alpha: -0.01, ..Gains::default() }, ..ok.clone() }, "gains.alpha"),
        (ExperimentSpec { gains: Gains { kc: f64::NAN, ..Gains::default() }, ..ok.clone() }, "gains.kc"),
        (ExperimentSpec { duration_s: 601.0, ..ok.clone() }, "duration_s"),
        (ExperimentSpec { duration_s: f64::INFINITY, ..ok.clone() }, "duration_s"),
        (
            ExperimentSpec {
                trajectory: TrajectorySpec::Bezier { order: 4, target_rad: f64::NAN, duration_s: 1.0 },
                ..ok.clone()
            },
            "trajectory.target_rad",
        ),
        (ExperimentSpec { arm: ArmParams { modes: 0, ..ArmParams::default() }, ..ok.clone() }, "arm.modes"),
    ];
    for (spec, field) in cases {
        let e = run_experiment(&spec).unwrap_err();
        assert_eq!(e.field, field, "{e}");
        assert!(e.to_string().starts_with(field) && e.reason.contains("must be"), "{e}");
    }
}

#[test]
fn identification_experiment_reproduces_fig5() {
    // Band-limited noise (0.3-25 Hz) on theta_m_ref with the inner loop only, as in Sec. V;
    // H1 of Gamma_c / theta_m_ref against the model's G_m G2.
    let spec = ExperimentSpec {
        controller: ControllerKind::Pd,
        trajectory: TrajectorySpec::Noise { rms_rad: 0.01, f_lo_hz: 0.3, f_hi_hz: 25.0 },
        duration_s: 120.0,
        plant: PlantPreset::Eq24,
        ..ExperimentSpec::default()
    };
    let run = run_experiment(&spec).unwrap();
    let u: Vec<f64> = run.samples.iter().map(|s| s.theta_m_ref).collect();
    let y: Vec<f64> = run.samples.iter().map(|s| s.gamma_c).collect();
    let est = welch::h1(&u, &y, 1.0 / TS, 4096).unwrap();
    let md = spec.model();
    let g = Gains::default();
    let d = DesignModel::default();
    let nk = ArmParams::default().nk();
    let ol = closed_loop::ClosedLoop::new(&md, ControllerKind::Pd, &g, &d, nk).unwrap();
    let mag = est.magnitude_db();
    // Off-resonance, the estimate sits on the model within 1.5 dB where coherence is high.
    for f in [2.0, 3.0, 4.5, 10.0, 13.0] {
        let k = est.frequency_hz.iter().position(|x| *x >= f).unwrap();
        let model_db = 20.0 * ol.response(&ol.c_gamma, std::f64::consts::TAU * est.frequency_hz[k]).norm().log10();
        assert!(est.coherence[k] > 0.9, "coherence at {f} Hz: {}", est.coherence[k]);
        assert!((mag[k] - model_db).abs() < 1.5, "{f} Hz: estimate {} dB vs model {model_db} dB", mag[k]);
    }
    // The peaks stand where the modes are.
    for (i, (lo, hi)) in [(0.5, 3.0), (3.0, 12.0), (12.0, 24.0)].iter().enumerate() {
        let (k, _) = est
            .frequency_hz
            .iter()
            .enumerate()
            .filter(|(_, f)| *f >= lo && *f <= hi)
            .max_by(|a, b| mag[a.0].total_cmp(&mag[b.0]))
            .unwrap();
        let f_mode = md.modes[i].frequency_hz();
        let df = est.frequency_hz[1];
        assert!(
            (est.frequency_hz[k] - f_mode).abs() <= 1.5 * df,
            "mode {}: peak at {} vs {f_mode}",
            i + 1,
            est.frequency_hz[k]
        );
    }
}

/// FNV-1a over every field of every sample, bit for bit.
fn fingerprint(r: &ExperimentRun) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |w: u64| {
        for b in w.to_le_bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for s in &r.samples {
        eat(s.t.to_bits());
        eat(s.seq);
        for x in s.signals() {
            eat(x.to_bits());
        }
        eat(u64::from(s.flags));
    }
    h
}

/// The simulation's numbers are pinned: records already stored were made by them, and a
/// replay or a digest check compares against them. A change that moves one bit of one sample
/// (a reordered sum, another integration) must bump `rt_core::MODEL_VERSION` and re-pin
/// these; a speed-up must not move any (issue 30 vectorised the two matrix-vector products
/// across rows, keeping each row's order of additions).
#[test]
fn the_simulation_is_pinned_bit_for_bit() {
    let cases = [
        (ExperimentSpec::default(), 0x303e_9383_c8d6_aeb1_u64),
        (ExperimentSpec { seed: 42, payload: Payload::new(0.3), ..ExperimentSpec::default() }, 0x45b9_4dce_6f8a_f2c8),
        (
            ExperimentSpec { seed: 7, controller: ControllerKind::Pd, ..ExperimentSpec::default() },
            0x6dbc_2cda_ab37_c33c,
        ),
        (
            ExperimentSpec {
                seed: 3,
                plant: PlantPreset::Eq24,
                controller: ControllerKind::IrcClassic,
                ..ExperimentSpec::default()
            },
            0x9012_9f16_00cf_da1c,
        ),
    ];
    let got: Vec<u64> = cases.iter().map(|(spec, _)| fingerprint(&run_experiment(spec).expect("runs"))).collect();
    let want: Vec<u64> = cases.iter().map(|c| c.1).collect();
    assert_eq!(rt_core::MODEL_VERSION, "1", "re-pin the fingerprints below with the new version");
    assert_eq!(got, want, "the simulation's samples changed (fingerprints {got:#x?})");
}
