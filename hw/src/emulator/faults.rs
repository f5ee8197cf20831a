//! The emulator's fault grammar (`--faults`): comma-separated `key=value`.
//!
//! | key | value | effect |
//! |---|---|---|
//! | `loss` | probability [0, 1] | each measurement frame is not sent |
//! | `dup` | probability [0, 1] | each frame is sent twice |
//! | `reorder` | probability [0, 1] | each frame is held back and sent after the next one |
//! | `corrupt` | probability [0, 1] | one byte of each frame is altered (its CRC no longer matches) |
//! | `delay_ms` | [0, 1000] | every frame leaves this late |
//! | `jitter_ms` | [0, 1000] | plus a uniform random extra delay up to this |
//! | `silence_at_s` | [0, 3600] | the node stops sending for `silence_for_s` (0.5 s), still ticking |
//! | `silence_for_s` | [0, 3600] | length of that silence |
//! | `reboot_at_s` | [0, 3600] | the node reboots: tick and time restart from 0, amplifier off |
//! | `stuck_sensor_at_s` | [0, 3600] | the strain ADC stops converting: code and sequence freeze |
//! | `glitch_at_s` | [0, 3600] | one frame's encoder count jumps by [`GLITCH_COUNTS`] |
//!
//! Times count from the first command that enables the amplifier (so "2 s into the first
//! experiment": a gateway answers every frame, but enables the amplifier only to run one). Random draws come from `--seed`, so a
//! run is repeatable tick for tick.

use crate::HwError;

/// The encoder jump of a glitch, counts (about 3 rad with the default calibration).
pub const GLITCH_COUNTS: i32 = 100_000;

/// A parsed `--faults` value.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultSpec {
    pub loss: f64,
    pub dup: f64,
    pub reorder: f64,
    pub corrupt: f64,
    pub delay_ms: f64,
    pub jitter_ms: f64,
    pub silence_at_s: Option<f64>,
    pub silence_for_s: f64,
    pub reboot_at_s: Option<f64>,
    pub stuck_sensor_at_s: Option<f64>,
    pub glitch_at_s: Option<f64>,
}

const KEYS: &str = "loss, dup, reorder, corrupt, delay_ms, jitter_ms, silence_at_s, silence_for_s, reboot_at_s, \
                    stuck_sensor_at_s, glitch_at_s";

impl FaultSpec {
    /// Parses `key=value,key=value`; an empty string is no fault. Errors name the key and
    /// its allowed range.
    pub fn parse(s: &str) -> Result<Self, HwError> {
        let mut f = FaultSpec { silence_for_s: 0.5, ..FaultSpec::default() };
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| HwError::invalid(format!("{part:?}"), format!("expected key=value (keys: {KEYS})")))?;
            let (k, v) = (k.trim(), v.trim());
            let num = |lo: f64, hi: f64, unit: &str| -> Result<f64, HwError> {
                let x: f64 = v.parse().map_err(|_| HwError::invalid(k, format!("{v:?} is not a number")))?;
                if x.is_finite() && (lo..=hi).contains(&x) {
                    Ok(x)
                } else {
                    Err(HwError::invalid(k, format!("must be in [{lo}, {hi}]{unit}, got {v}")))
                }
            };
            match k {
                "loss" => f.loss = num(0.0, 1.0, "")?,
                "dup" => f.dup = num(0.0, 1.0, "")?,
                "reorder" => f.reorder = num(0.0, 1.0, "")?,
                "corrupt" => f.corrupt = num(0.0, 1.0, "")?,
                "delay_ms" => f.delay_ms = num(0.0, 1000.0, " ms")?,
                "jitter_ms" => f.jitter_ms = num(0.0, 1000.0, " ms")?,
                "silence_at_s" => f.silence_at_s = Some(num(0.0, 3600.0, " s")?),
                "silence_for_s" => f.silence_for_s = num(0.0, 3600.0, " s")?,
                "reboot_at_s" => f.reboot_at_s = Some(num(0.0, 3600.0, " s")?),
                "stuck_sensor_at_s" => f.stuck_sensor_at_s = Some(num(0.0, 3600.0, " s")?),
                "glitch_at_s" => f.glitch_at_s = Some(num(0.0, 3600.0, " s")?),
                _ => return Err(HwError::invalid(k, format!("unknown fault (keys: {KEYS})"))),
            }
        }
        Ok(f)
    }
}

/// Seconds to node ticks.
pub(crate) fn ticks(s: f64) -> u64 {
    (s / rt_core::params::TS).round() as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_grammar_and_names_bad_keys_and_ranges() {
        let f = FaultSpec::parse("loss=0.01, dup=0.02,reorder=0.5,corrupt=0,delay_ms=0.3,jitter_ms=0.2,reboot_at_s=2")
            .unwrap();
        assert_eq!((f.loss, f.dup, f.reorder, f.delay_ms, f.jitter_ms), (0.01, 0.02, 0.5, 0.3, 0.2));
        assert_eq!(f.reboot_at_s, Some(2.0));
        assert_eq!(f.silence_for_s, 0.5);
        assert_eq!(FaultSpec::parse("").unwrap().loss, 0.0);
        assert!(FaultSpec::parse("loss=2").unwrap_err().to_string().contains("loss: must be in [0, 1]"));
        assert!(FaultSpec::parse("lose=0.1").unwrap_err().to_string().starts_with("lose: unknown fault"));
        assert!(FaultSpec::parse("glitch_at_s").unwrap_err().to_string().contains("key=value"));
        assert!(FaultSpec::parse("delay_ms=x").unwrap_err().to_string().contains("not a number"));
        assert!(FaultSpec::parse("jitter_ms=NaN").unwrap_err().to_string().contains("jitter_ms: must be in"));
    }
}
