//! Login throttling: after [`MAX_FAILURES`] wrong passwords for one account, or
//! [`MAX_FAILURES_PER_IP`] from one address, within [`WINDOW`], logins for it are answered
//! 429 with `Retry-After` until the window ends. Only password logins are throttled: an
//! attacker guessing a student's password cannot lock that student's API tokens out.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Wrong passwords one account may see per window.
pub const MAX_FAILURES: u32 = 5;
/// Wrong passwords one address may send per window (a lab's NAT holds many students).
pub const MAX_FAILURES_PER_IP: u32 = 30;
/// The window.
pub const WINDOW: Duration = Duration::from_secs(60);

/// Failed logins per key (`user:NAME`, `ip:ADDR`).
#[derive(Debug, Default)]
pub struct Throttle {
    failures: Mutex<HashMap<String, (u32, Instant)>>,
}

impl Throttle {
    /// Seconds to wait if `key` is over `limit`, else None.
    fn wait(&self, key: &str, limit: u32, now: Instant) -> Option<u64> {
        let mut m = self.failures.lock().expect("throttle lock");
        let (n, since) = *m.get(key)?;
        if now.duration_since(since) >= WINDOW {
            m.remove(key);
            return None;
        }
        (n >= limit).then(|| (WINDOW - now.duration_since(since)).as_secs().max(1))
    }

    /// Whether a login for `user` from `ip` may be tried now; else the seconds to wait.
    pub fn check(&self, user: &str, ip: Option<&str>) -> Result<(), u64> {
        let now = Instant::now();
        let by_user = self.wait(&format!("user:{user}"), MAX_FAILURES, now);
        let by_ip = ip.and_then(|ip| self.wait(&format!("ip:{ip}"), MAX_FAILURES_PER_IP, now));
        match by_user.max(by_ip) {
            Some(s) => Err(s),
            None => Ok(()),
        }
    }

    /// A wrong password.
    pub fn failed(&self, user: &str, ip: Option<&str>) {
        let now = Instant::now();
        let mut m = self.failures.lock().expect("throttle lock");
        // Forget old windows, so the map stays small under a spray of names.
        if m.len() > 10_000 {
            m.retain(|_, (_, since)| now.duration_since(*since) < WINDOW);
        }
        for key in std::iter::once(format!("user:{user}")).chain(ip.map(|ip| format!("ip:{ip}"))) {
            let e = m.entry(key).or_insert((0, now));
            if now.duration_since(e.1) >= WINDOW {
                *e = (0, now);
            }
            e.0 += 1;
        }
    }

    /// A right password: the account's count starts again.
    pub fn succeeded(&self, user: &str) {
        self.failures.lock().expect("throttle lock").remove(&format!("user:{user}"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn five_wrong_passwords_lock_the_account_not_the_others() {
        let t = Throttle::default();
        for _ in 0..MAX_FAILURES {
            assert!(t.check("ada", Some("10.0.0.1")).is_ok());
            t.failed("ada", Some("10.0.0.1"));
        }
        let wait = t.check("ada", Some("10.0.0.2")).unwrap_err();
        assert!((1..=60).contains(&wait), "{wait}");
        assert!(t.check("bob", Some("10.0.0.1")).is_ok(), "the address is not over its own limit");
        t.succeeded("ada");
        assert!(t.check("ada", None).is_ok());
    }
}
