//! The `rig-emulator` for the server's tests: the hw crate's process handle, panicking on a
//! missed deadline.

use std::time::Duration;

use hw::emulator::process::{next_to_current_exe, EmulatorProcess};
use serde_json::Value;

/// A running `rig-emulator` (`target/release/rig-emulator`, built with the workspace).
pub struct Emu(EmulatorProcess);

impl Emu {
    pub fn spawn(args: &[&str]) -> Self {
        let bin =
            next_to_current_exe().expect(
            "no rig-emulator beside the test binary: build it (cargo build --release -p hw --bin rig-emulator, or ./test.sh)",
        );
        Self(EmulatorProcess::spawn(&bin, args).expect("rig-emulator starts"))
    }

    /// The next line with `"event": name`, within `secs`.
    pub fn wait_for(&mut self, name: &str, secs: u64) -> Value {
        let v = self.0.wait_for(name, Duration::from_secs(secs));
        v.unwrap_or_else(|| panic!("no {name:?} line; saw {:?}", self.0.seen))
    }
}

impl std::ops::Deref for Emu {
    type Target = EmulatorProcess;
    fn deref(&self) -> &EmulatorProcess {
        &self.0
    }
}

impl std::ops::DerefMut for Emu {
    fn deref_mut(&mut self) -> &mut EmulatorProcess {
        &mut self.0
    }
}
