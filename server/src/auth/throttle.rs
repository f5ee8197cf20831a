//! Login throttling: after [`MAX_FAILURES`] attempts for one account, or
//! [`MAX_FAILURES_PER_IP`] from one address, within [`WINDOW`] (a right password gives its
//! attempt back), logins for it are answered 429 with `Retry-After` until the window ends.
//! Attempts are counted when they begin, before the password hash, so concurrency cannot
//! beat the limit; the address is the one `http::client` resolved, never a raw header. Only password logins are throttled: an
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
    /// Reserves one attempt for `user` from `ip`, before any hash: the attempt is counted at
    /// once, under one lock, so concurrent guesses cannot all pass a check that none has yet
    /// counted. Err: the seconds to wait (429).
    pub fn begin(&self, user: &str, ip: Option<&str>) -> Result<(), u64> {
        let now = Instant::now();
        let mut m = self.failures.lock().expect("throttle lock");
        // Forget old windows, so the map stays small under a spray of names.
        if m.len() > 10_000 {
            m.retain(|_, (_, since)| now.duration_since(*since) < WINDOW);
        }
        let keys: Vec<(String, u32)> = std::iter::once((format!("user:{user}"), MAX_FAILURES))
            .chain(ip.map(|ip| (format!("ip:{ip}"), MAX_FAILURES_PER_IP)))
            .collect();
        let mut wait = None;
        for (key, limit) in &keys {
            if let Some((n, since)) = m.get(key).copied() {
                let age = now.duration_since(since);
                if age < WINDOW && n >= *limit {
                    wait = wait.max(Some((WINDOW - age).as_secs().max(1)));
                }
            }
        }
        if let Some(w) = wait {
            return Err(w);
        }
        for (key, _) in keys {
            let e = m.entry(key).or_insert((0, now));
            if now.duration_since(e.1) >= WINDOW {
                *e = (0, now);
            }
            e.0 += 1;
        }
        Ok(())
    }

    /// A right password: the account's count starts again, and the address gets its attempt
    /// back (students behind one NAT logging in do not use up its budget).
    pub fn succeeded(&self, user: &str, ip: Option<&str>) {
        let mut m = self.failures.lock().expect("throttle lock");
        m.remove(&format!("user:{user}"));
        if let Some(e) = ip.and_then(|ip| m.get_mut(&format!("ip:{ip}"))) {
            e.0 = e.0.saturating_sub(1);
        }
    }
}

/// At most `n` events per key in any `window` (e-stops per user): Err is the seconds until
/// the oldest leaves the window.
#[derive(Debug)]
pub struct RateLimit {
    n: usize,
    window: Duration,
    events: Mutex<HashMap<String, std::collections::VecDeque<Instant>>>,
}

impl RateLimit {
    pub fn new(n: usize, window: Duration) -> Self {
        Self { n, window, events: Mutex::new(HashMap::new()) }
    }

    /// Counts one event for `key`, or refuses it.
    pub fn hit(&self, key: &str) -> Result<(), u64> {
        let now = Instant::now();
        let mut m = self.events.lock().expect("rate limit lock");
        if m.len() > 10_000 {
            let w = self.window;
            m.retain(|_, q| q.back().is_some_and(|t| now.duration_since(*t) < w));
        }
        let q = m.entry(key.to_string()).or_default();
        while q.front().is_some_and(|t| now.duration_since(*t) >= self.window) {
            q.pop_front();
        }
        if q.len() >= self.n {
            let oldest = q.front().copied().unwrap_or(now);
            return Err((self.window.saturating_sub(now.duration_since(oldest))).as_secs().max(1));
        }
        q.push_back(now);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn five_wrong_passwords_lock_the_account_not_the_others() {
        let t = Throttle::default();
        for _ in 0..MAX_FAILURES {
            assert!(t.begin("ada", Some("10.0.0.1")).is_ok());
        }
        let wait = t.begin("ada", Some("10.0.0.2")).unwrap_err();
        assert!((1..=60).contains(&wait), "{wait}");
        assert!(t.begin("bob", Some("10.0.0.1")).is_ok(), "the address is not over its own limit");
        t.succeeded("ada", None);
        assert!(t.begin("ada", None).is_ok());
        // An address's budget: every attempt counts; a right password gives one back.
        let t = Throttle::default();
        for i in 0..MAX_FAILURES_PER_IP {
            assert!(t.begin(&format!("u{i}"), Some("10.0.0.9")).is_ok());
        }
        assert!(t.begin("another", Some("10.0.0.9")).is_err());
        t.succeeded("u0", Some("10.0.0.9"));
        assert!(t.begin("another", Some("10.0.0.9")).is_ok());
    }

    #[test]
    fn a_rate_limit_counts_per_key() {
        let r = RateLimit::new(2, WINDOW);
        assert!(r.hit("ada").is_ok() && r.hit("ada").is_ok());
        assert!((1..=60).contains(&r.hit("ada").unwrap_err()));
        assert!(r.hit("bob").is_ok());
    }
}
