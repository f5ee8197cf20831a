//! A running `rig-emulator` process and its JSON state lines, for the tests of every crate
//! (and for scripts that rehearse a session against the emulator): spawn it, wait for an
//! event with a deadline, read what it said. Dropping the handle kills the process.

use std::io::{self, BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

/// A `rig-emulator` child process.
#[derive(Debug)]
pub struct EmulatorProcess {
    child: Child,
    lines: mpsc::Receiver<Value>,
    /// Every line read so far, in order.
    pub seen: Vec<Value>,
}

impl EmulatorProcess {
    /// Starts `bin` with `args`; its stdout is read line by line on a thread of its own.
    /// A line that is not JSON becomes `{"event": "unparsed", "line": ...}`.
    pub fn spawn(bin: &Path, args: &[&str]) -> io::Result<Self> {
        let mut child = Command::new(bin).args(args).stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn()?;
        let out = child.stdout.take().ok_or_else(|| io::Error::other("no stdout"))?;
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let v = serde_json::from_str(&line)
                    .unwrap_or_else(|_| serde_json::json!({"event": "unparsed", "line": line}));
                if tx.send(v).is_err() {
                    break;
                }
            }
        });
        Ok(Self { child, lines, seen: Vec::new() })
    }

    /// The next line with `"event": name`, read within `timeout`; None if none came.
    pub fn wait_for(&mut self, name: &str, timeout: Duration) -> Option<Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let v = self.lines.recv_timeout(left).ok()?;
            self.seen.push(v.clone());
            if v["event"] == name {
                return Some(v);
            }
        }
    }

    /// Every line so far, including those not waited for.
    pub fn drain(&mut self) -> &[Value] {
        while let Ok(v) = self.lines.try_recv() {
            self.seen.push(v);
        }
        &self.seen
    }

    pub fn id(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for EmulatorProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `rig-emulator` beside the running executable's directory's parent (a test binary in
/// `target/release/deps` finds `target/release/rig-emulator`), if it is there.
pub fn next_to_current_exe() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let p = exe.parent()?.parent()?.join("rig-emulator");
    p.is_file().then_some(p)
}
