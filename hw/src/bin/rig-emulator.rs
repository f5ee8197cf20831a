//! `rig-emulator`: the simulated arm behind the I/O node protocol, on UDP or a
//! pseudo-terminal, with faults. One JSON line on stdout per state change.
//!
//! ```text
//! rig-emulator --udp 127.0.0.1:9100 [--payload-kg 0.1] [--seed 1] [--faults loss=0.01,reboot_at_s=5]
//! rig-emulator --pty /tmp/arm1 ...
//! ```
//!
//! The node's 500 Hz timer is the host's clock here: it sleeps to absolute 2 ms deadlines
//! and, when the host wakes it late, starts the next period from now instead of catching up
//! (the frames stay one tick apart; the gateway sees a late frame). `--lockstep` starts each
//! tick as soon as the command for the previous one arrived, and waits up to
//! [`LOCKSTEP_WAIT`] for it: the exchange then runs faster than real time and a busy host
//! cannot make it miss deadlines, which is what the tests use (a lost frame costs that wait).

#![allow(clippy::print_stdout)]

use std::io::{self, Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use hw::emulator::pty::Pty;
use hw::emulator::{Emulator, EmulatorConfig, Event, FaultSpec, Outgoing};
use hw::link::serial::Framer;
use hw::link::MAX_FRAME;
use rt_core::params::Payload;

/// The flexible arm's I/O node, emulated.
#[derive(Debug, Parser)]
#[command(name = "rig-emulator", version)]
struct Args {
    /// Serve the node on UDP at this address (port 0: any free port; the first JSON line
    /// says which).
    #[arg(long, conflicts_with = "pty", required_unless_present = "pty")]
    udp: Option<SocketAddr>,
    /// Serve the node on a pseudo-terminal, with a symlink to it at this path.
    #[arg(long)]
    pty: Option<PathBuf>,
    /// Payload mass at the tip, kg, in [0, 0.3].
    #[arg(long, default_value_t = 0.0)]
    payload_kg: f64,
    /// Seeds the sensor noise and the fault draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Faults, comma-separated key=value: loss, dup, reorder, corrupt (probabilities);
    /// delay_ms, jitter_ms; silence_at_s, silence_for_s, reboot_at_s, stuck_sensor_at_s,
    /// glitch_at_s (seconds after the first command).
    #[arg(long, default_value = "")]
    faults: String,
    /// The node's watchdog, periods without a valid command before it latches safe.
    #[arg(long, default_value_t = rig_proto::node::WATCHDOG_PERIODS, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    watchdog_periods: u32,
    /// Tick as soon as each command arrives (at most one period later) instead of every 2 ms.
    #[arg(long)]
    lockstep: bool,
}

/// In lockstep, how long the node waits for the command before it ticks on anyway.
const LOCKSTEP_WAIT: Duration = Duration::from_millis(20);

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Release);
}

fn emit(line: &serde_json::Value) {
    let mut out = io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn emit_events(events: &mut Vec<Event>) {
    for e in events.drain(..) {
        emit(&serde_json::to_value(&e).unwrap_or_default());
    }
}

/// The node's end of the wire.
enum Port {
    Udp { sock: UdpSocket, peer: Option<SocketAddr> },
    Pty { pty: Pty, framer: Box<Framer> },
}

impl Port {
    /// Waits up to `timeout` for one incoming frame.
    fn recv(
        &mut self,
        buf: &mut [u8; MAX_FRAME],
        timeout: Duration,
    ) -> io::Result<Option<(usize, Option<SocketAddr>)>> {
        match self {
            Port::Udp { sock, .. } => {
                if !hw::link::wait_readable(sock.as_raw_fd(), timeout)? {
                    return Ok(None);
                }
                let mut big = [0u8; 512];
                match sock.recv_from(&mut big) {
                    Ok((n, from)) => {
                        let k = n.min(MAX_FRAME);
                        buf[..k].copy_from_slice(&big[..k]);
                        Ok(Some((if n > MAX_FRAME { 0 } else { k }, Some(from))))
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            io::ErrorKind::WouldBlock | io::ErrorKind::ConnectionRefused | io::ErrorKind::Interrupted
                        ) =>
                    {
                        Ok(None)
                    }
                    Err(e) => Err(e),
                }
            }
            Port::Pty { pty, framer } => {
                if let Some(n) = framer.next_frame(buf) {
                    return Ok(Some((n, None)));
                }
                if !pty.wait_readable(timeout)? {
                    return Ok(None);
                }
                match pty.master.read(framer.space()) {
                    Ok(n) => {
                        framer.filled(n);
                        Ok(framer.next_frame(buf).map(|n| (n, None)))
                    }
                    Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted) => Ok(None),
                    Err(e) => Err(e),
                }
            }
        }
    }

    fn send(&mut self, frame: &[u8]) {
        match self {
            Port::Udp { sock, peer } => {
                if let Some(p) = peer {
                    // Lost if nobody listens: like a frame on a wire without a gateway.
                    let _ = sock.send_to(frame, *p);
                }
            }
            Port::Pty { pty, .. } => {
                let mut out = [0u8; rig_proto::cobs::max_encoded_len(MAX_FRAME) + 1];
                let n = Framer::encode(frame, &mut out);
                // A full buffer (no gateway reading) drops the frame, as a UART would.
                let _ = pty.master.write(&out[..n]);
            }
        }
    }
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    let faults = match FaultSpec::parse(&args.faults) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("rig-emulator: --faults: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let cfg = EmulatorConfig {
        payload: Payload::new(args.payload_kg),
        seed: args.seed,
        faults,
        watchdog_periods: args.watchdog_periods,
    };
    let mut emu = match Emulator::new(cfg) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("rig-emulator: --payload-kg: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let port = if let Some(addr) = args.udp {
        match UdpSocket::bind(addr) {
            Ok(sock) => {
                if let Err(e) = sock.set_nonblocking(true) {
                    eprintln!("rig-emulator: --udp {addr}: {e}");
                    return std::process::ExitCode::from(1);
                }
                let local = sock.local_addr().map(|a| a.to_string()).unwrap_or_default();
                emit(&serde_json::json!({"event": "listening", "udp": local}));
                Port::Udp { sock, peer: None }
            }
            Err(e) => {
                eprintln!("rig-emulator: --udp {addr}: {e}");
                return std::process::ExitCode::from(1);
            }
        }
    } else {
        let path = args.pty.clone().expect("clap requires --udp or --pty");
        match Pty::open(&path) {
            Ok(pty) => {
                emit(&serde_json::json!({"event": "listening", "pty": path, "device": pty.slave_path}));
                Port::Pty { pty, framer: Box::default() }
            }
            Err(e) => {
                eprintln!("rig-emulator: --pty {}: {e}", path.display());
                return std::process::ExitCode::from(1);
            }
        }
    };
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    run(&mut emu, port, args.lockstep);
    emit(&serde_json::json!({"event": "exit", "counters": emu.counters}));
    std::process::ExitCode::SUCCESS
}

fn run(emu: &mut Emulator, mut port: Port, lockstep: bool) {
    const PERIOD: Duration = Duration::from_millis(2);
    let mut next = Instant::now();
    let mut queue: Vec<(Instant, [u8; rig_proto::MEASUREMENT_LEN])> = Vec::with_capacity(16);
    let mut out: Vec<Outgoing> = Vec::with_capacity(4);
    let mut events: Vec<Event> = Vec::with_capacity(8);
    let mut buf = [0u8; MAX_FRAME];
    while !STOP.load(Ordering::Acquire) {
        let now = Instant::now();
        if now >= next {
            out.clear();
            emu.tick(&mut out, &mut events);
            for o in &out {
                queue.push((now + Duration::from_micros(o.delay_us), o.bytes));
            }
            next = if lockstep {
                now + LOCKSTEP_WAIT
            } else if now.duration_since(next) >= PERIOD {
                // Late by more than a period: start again from now, never a burst.
                now + PERIOD
            } else {
                next + PERIOD
            };
        }
        // Frames whose delay is over, oldest first.
        queue.sort_by_key(|q| q.0);
        while queue.first().is_some_and(|q| q.0 <= Instant::now()) {
            let (_, bytes) = queue.remove(0);
            port.send(&bytes);
        }
        emit_events(&mut events);
        let wake = queue.first().map_or(next, |q| q.0.min(next));
        let timeout = wake.saturating_duration_since(Instant::now());
        if timeout.is_zero() {
            continue;
        }
        match port.recv(&mut buf, timeout) {
            Ok(Some((n, from))) => {
                if emu.on_frame(&buf[..n], &mut events) {
                    if let (Port::Udp { peer, .. }, Some(f)) = (&mut port, from) {
                        *peer = Some(f);
                    }
                }
                if lockstep && emu.answered() {
                    next = next.min(Instant::now());
                }
                emit_events(&mut events);
            }
            Ok(None) => {}
            Err(e) => {
                eprintln!("rig-emulator: receive failed: {e}");
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
}
