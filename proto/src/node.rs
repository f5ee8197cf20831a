//! The node's side of the exchange: which command it applies, and its watchdog.
//!
//! A firmware calls [`Node::begin_tick`] on its 500 Hz timer, samples its sensors, sends
//! [`Node::measurement`], and hands every valid command frame it receives to
//! [`Node::on_command`]; it drives the amplifier with [`Node::output`]. The rules
//! (`hw/PROTOCOL.md`, "The node"):
//!
//! * a command applies only if it answers the tick just sent, and only once;
//! * `ENABLE` off means 0 V and the amplifier disabled;
//! * once the node has had a valid command, [`WATCHDOG_PERIODS`] periods without one latch it
//!   safe (0 V, amplifier disabled, `LATCHED`) until a command with `CLEAR_LATCH` arrives;
//! * `BOOTED` is set from boot until the first valid command.

use crate::frame::{flags, status, Command, Measurement};

/// Periods without a valid command after which the node latches safe.
pub const WATCHDOG_PERIODS: u32 = 5;

/// What drives the amplifier now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Output {
    pub enabled: bool,
    pub voltage_mv: i16,
}

/// What became of a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandOutcome {
    /// Applied from now on.
    Applied(Output),
    /// It cleared the latched watchdog (and was applied).
    Cleared(Output),
    /// Valid but not applied: the watchdog is latched and it does not clear it. It still
    /// counts as a sign of life.
    Latched,
    /// It answers another tick than the one just sent (late, early, or a duplicate).
    Stale,
}

/// The watchdog latched at `tick`, `periods` after the last valid command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogLatched {
    pub tick: u32,
    pub periods: u32,
}

/// The node's protocol state.
#[derive(Debug, Clone)]
pub struct Node {
    /// The tick last begun; `None` before the first.
    tick: Option<u32>,
    /// Tick of the last valid command; `None` before the first since boot.
    last_valid: Option<u32>,
    /// A command has been applied for the current tick.
    answered: bool,
    latched: bool,
    booted: bool,
    out: Output,
    applied_tick: u32,
    watchdog_periods: u32,
}

impl Default for Node {
    fn default() -> Self {
        Self::new(WATCHDOG_PERIODS)
    }
}

impl Node {
    /// A node just booted, with its watchdog at `watchdog_periods` (at least 1).
    pub fn new(watchdog_periods: u32) -> Self {
        Self {
            tick: None,
            last_valid: None,
            answered: false,
            latched: false,
            booted: true,
            out: Output::default(),
            applied_tick: 0,
            watchdog_periods: watchdog_periods.max(1),
        }
    }

    /// The timer fired: a new tick begins (0 after boot, then +1, wrapping). Runs the
    /// watchdog first; reports it if it latched now.
    pub fn begin_tick(&mut self) -> (u32, Option<WatchdogLatched>) {
        let tick = self.tick.map_or(0, |t| t.wrapping_add(1));
        self.tick = Some(tick);
        self.answered = false;
        let mut latched = None;
        if let Some(last) = self.last_valid {
            let periods = tick.wrapping_sub(last);
            if !self.latched && periods >= self.watchdog_periods {
                self.latched = true;
                self.out = Output::default();
                latched = Some(WatchdogLatched { tick, periods });
            }
        }
        (tick, latched)
    }

    /// The measurement frame for the tick just begun, around what the sensors read.
    pub fn measurement(
        &self,
        time_us: u64,
        encoder: i32,
        strain: i32,
        strain_seq: u16,
        extra_status: u16,
    ) -> Measurement {
        let mut st = extra_status & (status::AMP_FAULT | status::ADC_STALE);
        if self.out.enabled {
            st |= status::AMP_ENABLED;
        }
        if self.latched {
            st |= status::LATCHED;
        }
        if self.booted {
            st |= status::BOOTED;
        }
        Measurement {
            status: st,
            tick: self.tick.unwrap_or(0),
            time_us,
            encoder,
            strain,
            strain_seq,
            applied_mv: self.out.voltage_mv,
            applied_tick: self.applied_tick,
        }
    }

    /// A command frame arrived (already decoded, so its CRC was good).
    pub fn on_command(&mut self, cmd: &Command) -> CommandOutcome {
        let Some(tick) = self.tick else { return CommandOutcome::Stale };
        if cmd.answers_tick != tick || self.answered {
            return CommandOutcome::Stale;
        }
        self.answered = true;
        self.last_valid = Some(tick);
        self.booted = false;
        let cleared = self.latched && cmd.flags & flags::CLEAR_LATCH != 0;
        if cleared {
            self.latched = false;
        }
        if self.latched {
            return CommandOutcome::Latched;
        }
        let enabled = cmd.flags & flags::ENABLE != 0;
        self.out = Output { enabled, voltage_mv: if enabled { cmd.voltage_mv } else { 0 } };
        self.applied_tick = tick;
        if cleared {
            CommandOutcome::Cleared(self.out)
        } else {
            CommandOutcome::Applied(self.out)
        }
    }

    /// What the amplifier is driven with.
    pub fn output(&self) -> Output {
        self.out
    }

    pub fn latched(&self) -> bool {
        self.latched
    }

    /// Tick of the last valid command (`None` before the first since boot).
    pub fn last_valid(&self) -> Option<u32> {
        self.last_valid
    }

    /// What the node is driving reported for a fault of its own (over-current...): the
    /// firmware calls this, and the amplifier is disabled until the next applied command.
    pub fn disable(&mut self) {
        self.out = Output::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(tick: u32, mv: i16, fl: u16) -> Command {
        Command { flags: fl, answers_tick: tick, voltage_mv: mv }
    }

    #[test]
    fn applies_only_the_answer_to_the_tick_just_sent_and_only_once() {
        let mut n = Node::default();
        let (t0, _) = n.begin_tick();
        assert_eq!(t0, 0);
        assert!(n.measurement(0, 0, 0, 0, 0).status & status::BOOTED != 0);
        assert_eq!(n.on_command(&cmd(1, 100, flags::ENABLE)), CommandOutcome::Stale);
        assert_eq!(
            n.on_command(&cmd(0, 100, flags::ENABLE)),
            CommandOutcome::Applied(Output { enabled: true, voltage_mv: 100 })
        );
        assert_eq!(n.on_command(&cmd(0, 900, flags::ENABLE)), CommandOutcome::Stale, "a second answer");
        let (t1, _) = n.begin_tick();
        let m = n.measurement(2000, 0, 0, 0, 0);
        assert_eq!((m.tick, m.applied_tick, m.applied_mv), (t1, 0, 100));
        assert_eq!(m.status & status::BOOTED, 0);
        assert_eq!(m.status & status::AMP_ENABLED, status::AMP_ENABLED);
        assert_eq!(n.on_command(&cmd(0, 5, flags::ENABLE)), CommandOutcome::Stale, "late");
        assert_eq!(n.on_command(&cmd(1, 5, 0)), CommandOutcome::Applied(Output { enabled: false, voltage_mv: 0 }));
    }

    #[test]
    fn the_watchdog_latches_after_five_silent_periods_and_only_clear_latch_releases_it() {
        let mut n = Node::default();
        // No watchdog before the first command: a node nobody talks to is already safe.
        for _ in 0..20 {
            assert_eq!(n.begin_tick().1, None);
        }
        let (t, _) = n.begin_tick();
        n.on_command(&cmd(t, 2000, flags::ENABLE));
        for k in 1..WATCHDOG_PERIODS {
            let (_, w) = n.begin_tick();
            assert_eq!(w, None, "period {k}");
            assert_eq!(n.output().voltage_mv, 2000, "held until the watchdog");
        }
        let (tl, w) = n.begin_tick();
        assert_eq!(w, Some(WatchdogLatched { tick: tl, periods: WATCHDOG_PERIODS }));
        assert_eq!(tl, t + WATCHDOG_PERIODS);
        assert_eq!(n.output(), Output::default());
        assert!(n.measurement(0, 0, 0, 0, 0).status & status::LATCHED != 0);
        // Valid commands without CLEAR_LATCH keep it latched (and do not re-latch it).
        let (t, w) = n.begin_tick();
        assert_eq!(w, None);
        assert_eq!(n.on_command(&cmd(t, 2000, flags::ENABLE)), CommandOutcome::Latched);
        assert_eq!(n.output(), Output::default());
        let (t, _) = n.begin_tick();
        assert_eq!(
            n.on_command(&cmd(t, 300, flags::ENABLE | flags::CLEAR_LATCH)),
            CommandOutcome::Cleared(Output { enabled: true, voltage_mv: 300 })
        );
        assert!(!n.latched());
    }

    #[test]
    fn ticks_wrap() {
        let mut n = Node { tick: Some(u32::MAX - 1), last_valid: Some(u32::MAX - 1), ..Node::default() };
        assert_eq!(n.begin_tick(), (u32::MAX, None));
        assert_eq!(n.begin_tick(), (0, None));
        assert_eq!(
            n.on_command(&cmd(0, 1, flags::ENABLE)),
            CommandOutcome::Applied(Output { enabled: true, voltage_mv: 1 })
        );
    }
}
