//! Time for the link and the simulator, passed in rather than read: the
//! system clock for real runs, and a virtual clock that tests advance
//! themselves, so that timeouts, heartbeats and motor timing are tested
//! without sleeping and without timing flakiness.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A monotonic millisecond clock that can also wait.
pub trait Clock: Send + Sync {
    /// Milliseconds since the clock's own start.
    fn now_ms(&self) -> u64;
    /// Wait `ms` milliseconds (a virtual clock just advances).
    fn sleep_ms(&self, ms: u64);
}

impl<C: Clock + ?Sized> Clock for Arc<C> {
    fn now_ms(&self) -> u64 {
        (**self).now_ms()
    }
    fn sleep_ms(&self, ms: u64) {
        (**self).sleep_ms(ms)
    }
}

/// Wall time.
#[derive(Debug, Clone)]
pub struct SystemClock {
    start: Instant,
}

impl SystemClock {
    pub fn new() -> Self {
        SystemClock {
            start: Instant::now(),
        }
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now_ms(&self) -> u64 {
        self.start.elapsed().as_millis() as u64
    }
    fn sleep_ms(&self, ms: u64) {
        std::thread::sleep(Duration::from_millis(ms));
    }
}

/// A clock that only moves when told to (or when someone sleeps on it).
/// Clones share the same time.
#[derive(Debug, Clone, Default)]
pub struct VirtualClock {
    now: Arc<AtomicU64>,
}

impl VirtualClock {
    pub fn new() -> Self {
        Self::default()
    }
    /// Move time forward by `ms`.
    pub fn advance(&self, ms: u64) {
        self.now.fetch_add(ms, Ordering::SeqCst);
    }
}

impl Clock for VirtualClock {
    fn now_ms(&self) -> u64 {
        self.now.load(Ordering::SeqCst)
    }
    fn sleep_ms(&self, ms: u64) {
        self.advance(ms);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_clock_moves_only_when_told_and_clones_share_it() {
        let c = VirtualClock::new();
        let d = c.clone();
        assert_eq!(c.now_ms(), 0);
        c.sleep_ms(40);
        d.advance(2);
        assert_eq!(c.now_ms(), 42);
        assert_eq!(d.now_ms(), 42);
    }

    #[test]
    fn system_clock_is_monotonic() {
        let c = SystemClock::new();
        let a = c.now_ms();
        c.sleep_ms(2);
        assert!(c.now_ms() > a);
    }
}
