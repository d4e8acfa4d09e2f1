//! For clients of the service: awaiting lock-step round trips with the least latency.

use std::future::Future;
use std::task::Poll;
use std::time::{Duration, Instant};

/// Awaits a client's round trips, polling the socket instead of sleeping while they are short.
///
/// A sleeping thread's wake-up when a response lands costs 20–50 µs on a 2-core VM (its core is
/// often halted), as much as a small batch's whole round trip. A round trip whose predecessor took
/// at most [`RoundTrips::SPIN`] is awaited polling for up to that long; longer ones (large
/// batches, whose step needs both cores) sleep at once, so the polling never takes a core from
/// the server's step. Meant for a current-thread runtime, where a yield makes the runtime poll
/// its sockets without blocking.
#[derive(Debug, Default)]
pub struct RoundTrips {
    last: Duration,
}

impl RoundTrips {
    /// Longest polling wait, and the longest last round trip that makes the next one poll.
    pub const SPIN: Duration = Duration::from_micros(150);

    pub fn new() -> Self {
        Self::default()
    }

    /// Awaits `round_trip`, polling or asleep as its predecessor's duration says.
    pub async fn wait<F: Future>(&mut self, round_trip: F) -> F::Output {
        let spin = if self.last <= Self::SPIN { Self::SPIN } else { Duration::ZERO };
        let start = Instant::now();
        let out = spin_then_wait(round_trip, spin).await;
        self.last = start.elapsed();
        out
    }
}

/// Polls `fut` for up to `spin`, yielding to the runtime in between, then waits for it asleep.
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
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "current_thread")]
    async fn polls_short_round_trips_and_sleeps_through_long_ones() {
        let mut trips = RoundTrips::new();
        // A short one completes while polling (the first one polls: nothing is known yet).
        assert_eq!(trips.wait(async { 7 }).await, 7);
        assert!(trips.last <= RoundTrips::SPIN);
        // A long one still completes, and the next one sleeps from the start.
        let long = RoundTrips::SPIN * 4;
        trips.wait(tokio::time::sleep(long)).await;
        assert!(trips.last >= long);
        let ready = trips.wait(async { "done" }).await;
        assert_eq!(ready, "done");
    }
}
