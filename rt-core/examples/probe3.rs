use rt_core::analysis::{closed_loop::*, frf::*};
use rt_core::controller::*;
use rt_core::model::ModalModel;
use rt_core::params::*;
fn main() {
    let arm = ArmParams::default();
    let mut sens = SensorParams::default();
    if let Ok(g) = std::env::var("GG") {
        sens.gauge_gain = g.parse().unwrap();
    }
    for plant in [PlantPreset::Table1, PlantPreset::Eq24] {
        for m in [0.0, 0.3] {
            let model = ModalModel::new(plant, &arm, &sens, &Payload::new(m));
            for kind in [ControllerKind::Irc, ControllerKind::IrcClassic, ControllerKind::Pd] {
                let cl = ClosedLoop::new(&model, kind, &Gains::default(), &DesignModel::default(), arm.nk()).unwrap();
                let st = stability(&cl, m);
                let fr = model_frf(&model, kind, &Gains::default(), &DesignModel::default(), arm.nk(), 0.1, 50.0, 50)
                    .unwrap();
                eprintln!(
                    "{plant:?} M={m} {kind:?}: stable={} maxz={:.5} att={:?} dc={:.4}",
                    st.stable,
                    st.max_z_abs,
                    fr.attenuation_db.iter().map(|x| format!("{x:.1}")).collect::<Vec<_>>(),
                    fr.tip_dc_gain
                );
                if kind == ControllerKind::Irc {
                    for p in st.poles.iter().take(8) {
                        eprintln!("   {:.3} {:+.3}j", p.re, p.im);
                    }
                }
            }
        }
    }
}
