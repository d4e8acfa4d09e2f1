//! Awaiting lock-step exchanges with the least latency: a client's round trips, and the server's
//! wait for the next request of a step stream.

use std::future::Future;
use std::task::Poll;
use std::time::{Duration, Instant};

/// Awaits a client's round trips, polling the socket instead of sleeping while they are short.
///
/// A sleeping thread's wake-up when a response lands costs 20–50 µs on a 2-core VM (its core is
/// often halted), as much as a small batch's whole round trip. A round trip is awaited polling
/// for up to [`RoundTrips::SPIN`] when one of the last [`RoundTrips::RECENT`] took at most that
/// long; when none did (large batches, whose step needs both cores) it sleeps at once, so the
/// polling never takes a core from the server's step. Deciding on the fastest recent trip, not the
/// last one, and polling every [`RoundTrips::PROBE`]th trip regardless, keep one slow trip from
/// locking a small batch into sleeping waits (a slept wait is itself slower, so the last trip
/// alone kept saying "sleep": 168 µs round trips in a run that otherwise had 35–95 µs).
/// Meant for a current-thread runtime, where a yield makes the runtime poll its sockets without
/// blocking. The server awaits the next request of a large batch's step stream with it as well
/// (`Gaps` in the service): there the "round trip" is the client's turn (its decoding, its
/// policy, the next request), polled while the client comes back quickly (a training loop
/// stepping back to back) and asleep while it does not.
#[derive(Debug, Default)]
pub struct RoundTrips {
    recent: [Duration; RoundTrips::RECENT],
    count: usize,
}

impl RoundTrips {
    /// Longest polling wait, and the longest recent round trip that makes the next one poll.
    pub const SPIN: Duration = Duration::from_micros(400);
    /// How many of the last round trips the choice looks at.
    pub const RECENT: usize = 8;
    /// Every this many round trips polls whatever the recent ones took.
    pub const PROBE: usize = 32;

    pub fn new() -> Self {
        Self::default()
    }

    /// Whether the next round trip is awaited polling.
    pub fn polls(&self) -> bool {
        self.count % Self::PROBE == 0 || self.recent.iter().any(|&t| t <= Self::SPIN)
    }

    /// Awaits `round_trip`, polling or asleep as the recent round trips say.
    pub async fn wait<F: Future>(&mut self, round_trip: F) -> F::Output {
        let spin = if self.polls() { Self::SPIN } else { Duration::ZERO };
        let start = Instant::now();
        let out = spin_then_wait(round_trip, spin).await;
        self.recent[self.count % Self::RECENT] = start.elapsed();
        self.count += 1;
        out
    }
}

/// Polls `fut` for up to `spin`, yielding to the runtime and to the OS in between (so that the
/// polling never keeps a runnable thread, such as a local server's step, off this core), then
/// waits for it asleep.
async fn spin_then_wait<F: Future>(fut: F, spin: Duration) -> F::Output {
    let mut fut = std::pin::pin!(fut);
    let until = Instant::now() + spin;
    loop {
        if let Poll::Ready(out) = std::future::poll_fn(|cx| Poll::Ready(fut.as_mut().poll(cx))).await {
            return out;
        }
        if Instant::now() >= until {
            return fut.await;
        }
        tokio::task::yield_now().await;
        std::thread::yield_now();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "current_thread")]
    async fn polls_while_recent_round_trips_are_short_and_probes_while_they_are_long() {
        let mut trips = RoundTrips::new();
        // Nothing known yet: poll. A short one completes while polling.
        assert!(trips.polls());
        assert_eq!(trips.wait(async { 7 }).await, 7);
        // Long ones still complete; one short trip among the recent ones keeps the polling.
        let long = RoundTrips::SPIN * 4;
        for _ in 1..RoundTrips::RECENT {
            trips.wait(tokio::time::sleep(long)).await;
            assert!(trips.polls(), "a short trip is still among the recent ones");
        }
        // Once every recent trip was long, the next ones sleep, except every PROBE-th.
        trips.wait(tokio::time::sleep(long)).await;
        assert!(!trips.polls());
        while trips.count % RoundTrips::PROBE != 0 {
            assert!(!trips.polls());
            trips.wait(tokio::time::sleep(long)).await;
        }
        assert!(trips.polls(), "the probe");
        // A short probe brings the polling back.
        assert_eq!(trips.wait(async { "done" }).await, "done");
        assert!(trips.polls());
    }
}
