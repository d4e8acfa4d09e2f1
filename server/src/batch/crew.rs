//! The threads of a parallel step: the caller and the pool's helpers that get to it in time.
//!
//! A step's work is *offered* to the helpers ([`Offer`]): a helper that claims the offer before
//! the caller closes it works alongside the caller, and the caller waits for it; one that comes
//! later (asleep when the step began, or busy with another batch of a shared pool) finds the offer
//! closed and does nothing. So a step never waits for a thread to wake: with rayon's scope the
//! caller had to join every spawned helper, and a helper that had fallen asleep started 10–50 µs
//! late in 5–13 % of back-to-back steps (a VM's wake-up), while the caller had long finished.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Longest the helpers poll for the next step after one (see [`Warm`]).
const WARM_SPIN: Duration = Duration::from_micros(200);

/// Past this, the caller waiting for a helper that claimed the offer sleeps until the helper is
/// done (a preempted helper): a caller that kept its core, even yielding, left the helper queued
/// behind other processes on its own core for a scheduler time slice (steps of several ms when
/// the cores were oversubscribed).
const JOIN_SPIN: Duration = Duration::from_micros(100);

/// Runs `work` on the calling thread and on up to `helpers` of `pool`'s threads together (each
/// `work` call takes jobs no other has taken, and returns when none are left); returns when
/// every thread that took part has returned. A panic in a helper's `work` is resumed here.
/// `work`'s argument is the thread's seat, the same for a thread every step: 0 for the caller,
/// `1 + i` for the pool's thread `i`.
pub(super) fn run(pool: &rayon::ThreadPool, helpers: usize, warm: Option<&mut Warm>, work: &(dyn Fn(usize) + Sync)) {
    let offer = Arc::new(Offer::new(work));
    let keep = warm.as_ref().is_some_and(|w| w.recent());
    if let Some(w) = &warm {
        w.board.post(&offer);
    }
    // Helpers not polling get the offer as a rayon task (one that comes late finds it closed).
    for _ in warm.as_ref().map_or(0, |w| w.polling())..helpers {
        let offer = Arc::clone(&offer);
        pool.spawn(move || offer.help());
    }
    {
        let _closing = Closing(&offer);
        work(0);
    }
    if let Some(w) = warm {
        w.end(pool, helpers, keep);
    }
    offer.rethrow();
}

/// `work` with its lifetime erased, so that `'static` helper tasks can hold it.
struct Erased(*const (dyn Fn(usize) + Sync + 'static));

// SAFETY: the pointee is `Sync`; it is only called through `Offer::help`, while the caller keeps
// it alive (see there).
unsafe impl Send for Erased {}
unsafe impl Sync for Erased {}

/// One step's work, open to helpers until the caller closes it.
struct Offer {
    work: Erased,
    /// The caller, woken by the last helper to return after the offer closed.
    caller: std::thread::Thread,
    /// Helpers that have claimed the offer and not yet returned.
    active: AtomicUsize,
    closed: AtomicBool,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

impl Offer {
    fn new(work: &(dyn Fn(usize) + Sync)) -> Self {
        // SAFETY: only the lifetime changes; `Closing` keeps `work` borrowed until no helper can
        // call it any more.
        let work =
            unsafe { std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), *const (dyn Fn(usize) + Sync)>(work) };
        Self {
            work: Erased(work),
            caller: std::thread::current(),
            active: AtomicUsize::new(0),
            closed: AtomicBool::new(false),
            panic: Mutex::default(),
        }
    }

    /// A helper's part: the work, if the offer is still open.
    fn help(&self) {
        // Sequentially consistent with `Closing::drop`'s store and load: either the caller sees
        // this claim and waits for it, or this sees the offer closed.
        self.active.fetch_add(1, Ordering::SeqCst);
        if !self.closed.load(Ordering::SeqCst) {
            // SAFETY: the offer is open and claimed, so the caller's borrow of `work` lasts until
            // the claim is released below.
            let work = unsafe { &*self.work.0 };
            let seat = 1 + rayon::current_thread_index().unwrap_or(0);
            if let Err(p) = catch_unwind(AssertUnwindSafe(|| work(seat))) {
                *self.panic.lock().unwrap_or_else(PoisonError::into_inner) = Some(p);
            }
        }
        // The caller sees everything the work wrote. Sequentially consistent with the close:
        // either the caller sees no claim left, or this sees the offer closed and wakes it (a
        // wake-up before the caller sleeps is kept for it).
        if self.active.fetch_sub(1, Ordering::SeqCst) == 1 && self.closed.load(Ordering::SeqCst) {
            self.caller.unpark();
        }
    }

    fn rethrow(&self) {
        if let Some(p) = self.panic.lock().unwrap_or_else(PoisonError::into_inner).take() {
            resume_unwind(p);
        }
    }
}

/// Closes the offer and waits for the helpers that claimed it, also when the caller's own work
/// unwinds (the helpers borrow the caller's data).
struct Closing<'a>(&'a Offer);

impl Drop for Closing<'_> {
    fn drop(&mut self) {
        self.0.closed.store(true, Ordering::SeqCst);
        let start = Instant::now();
        while self.0.active.load(Ordering::SeqCst) > 0 {
            if start.elapsed() < JOIN_SPIN {
                std::hint::spin_loop();
            } else {
                std::thread::park_timeout(Duration::from_millis(1));
            }
        }
    }
}

/// Keeps the helpers of a batch's own pool polling for the next step between back-to-back steps,
/// for up to [`WARM_SPIN`] after one when the caller came back quickly last time: they claim the
/// next offer from the board the moment it is posted, and go on polling after it. A rayon thread
/// with no work yields a few dozen times, then sleeps, and waking it from another core costs
/// 20–50 µs on a VM, about the gap between two steps of a training loop. A caller that comes
/// back late (a policy's forward pass in between) gets no polling: the helpers sleep and leave it
/// the cores.
pub(super) struct Warm {
    board: Arc<Board>,
    last_end: Option<Instant>,
    /// How long the helpers poll, and the longest gap between steps that earns it.
    spin: Duration,
}

impl Default for Warm {
    fn default() -> Self {
        Self { board: Arc::default(), last_end: None, spin: WARM_SPIN }
    }
}

/// The offer of the latest step, for the polling helpers.
struct Board {
    /// Offers posted.
    epoch: AtomicUsize,
    offer: Mutex<Option<Arc<Offer>>>,
    /// The epoch of the last step that ended, and until when after it (ns from `origin`) the
    /// helpers poll.
    ended: AtomicUsize,
    until: AtomicU64,
    origin: Instant,
    /// Helpers polling.
    pollers: AtomicUsize,
}

impl Default for Board {
    fn default() -> Self {
        Self {
            epoch: AtomicUsize::new(0),
            offer: Mutex::default(),
            ended: AtomicUsize::new(0),
            until: AtomicU64::new(0),
            origin: Instant::now(),
            pollers: AtomicUsize::new(0),
        }
    }
}

impl Board {
    fn now(&self) -> u64 {
        self.origin.elapsed().as_nanos() as u64
    }

    fn post(&self, offer: &Arc<Offer>) {
        *self.offer.lock().unwrap_or_else(PoisonError::into_inner) = Some(Arc::clone(offer));
        self.epoch.fetch_add(1, Ordering::SeqCst);
    }

    /// Helps with the offer posted last.
    fn help(&self) {
        let offer = self.offer.lock().unwrap_or_else(PoisonError::into_inner).clone();
        if let Some(offer) = offer {
            offer.help();
        }
    }

    /// A polling helper: helps with each offer posted after `seen`, until a step has ended and
    /// its polling time has passed with no new offer.
    fn poll(&self, mut seen: usize) {
        loop {
            let epoch = self.epoch.load(Ordering::Acquire);
            if epoch != seen {
                seen = epoch;
                self.help();
            } else if self.ended.load(Ordering::Acquire) == seen && self.now() > self.until.load(Ordering::Relaxed) {
                break;
            } else {
                // Yield to the OS, not just spin: with the cores oversubscribed (other processes
                // busy), a poller that never gave its core away was preempted for whole time
                // slices, in the middle of its jobs too (5 % of steps took over 1 ms, against 0.1 %).
                std::thread::yield_now();
            }
        }
        // Sequentially consistent with `run`'s post and count: an offer posted while this
        // stopped is either seen here or gets a rayon task.
        self.pollers.fetch_sub(1, Ordering::SeqCst);
        if self.epoch.load(Ordering::SeqCst) != seen {
            self.help();
        }
    }
}

impl Warm {
    /// Whether the caller came back within the polling time of the last step's end.
    fn recent(&self) -> bool {
        self.last_end.is_some_and(|t| t.elapsed() <= self.spin)
    }

    /// Helpers polling now (an upper bound: one may be stopping).
    fn polling(&self) -> usize {
        self.board.pollers.load(Ordering::SeqCst)
    }

    /// Ends a step: the helpers poll for the polling time if `keep` (started if not polling
    /// yet), else stop.
    fn end(&mut self, pool: &rayon::ThreadPool, helpers: usize, keep: bool) {
        let board = &self.board;
        let seen = board.epoch.load(Ordering::Acquire);
        let spin = if keep { self.spin.as_nanos() as u64 } else { 0 };
        board.until.store(board.now() + spin, Ordering::Relaxed);
        board.ended.store(seen, Ordering::Release);
        if keep {
            for _ in board.pollers.load(Ordering::SeqCst)..helpers {
                board.pollers.fetch_add(1, Ordering::SeqCst);
                let board = Arc::clone(board);
                pool.spawn(move || board.poll(seen));
            }
        }
        self.last_end = Some(Instant::now());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::thread::ThreadId;

    /// Work of `jobs` jobs for [`run`]: each taken once, noting the thread that ran it.
    struct Jobs {
        /// `drain` calls.
        calls: AtomicUsize,
        next: AtomicUsize,
        ran: Mutex<Vec<ThreadId>>,
        jobs: usize,
    }

    impl Jobs {
        fn new(jobs: usize) -> Self {
            Self { calls: AtomicUsize::new(0), next: AtomicUsize::new(0), ran: Mutex::default(), jobs }
        }

        fn drain(&self, each: Duration) {
            self.calls.fetch_add(1, Ordering::Relaxed);
            while self.next.fetch_add(1, Ordering::Relaxed) < self.jobs {
                std::thread::sleep(each);
                self.ran.lock().unwrap().push(std::thread::current().id());
            }
        }

        /// Jobs run, and how many of them by the calling thread.
        fn counts(&self) -> (usize, usize) {
            let ran = self.ran.lock().unwrap();
            (ran.len(), ran.iter().filter(|&&t| t == std::thread::current().id()).count())
        }
    }

    fn pool() -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap()
    }

    #[test]
    fn caller_and_helper_share_the_jobs() {
        let (pool, jobs) = (pool(), Jobs::new(200));
        run(&pool, 1, None, &|_| jobs.drain(Duration::from_micros(200)));
        let (all, own) = jobs.counts();
        assert_eq!(all, 200, "every job ran once");
        assert!(own < 200, "the helper took part ({own} of 200 by the caller)");
    }

    #[test]
    fn a_busy_helper_neither_holds_the_step_nor_runs_it_late() {
        let pool = pool();
        let (unblock, blocked) = std::sync::mpsc::channel::<()>();
        pool.spawn(move || {
            let _ = blocked.recv();
        });
        let jobs = Jobs::new(20);
        let work = |_| jobs.drain(Duration::from_micros(100));
        let start = Instant::now();
        run(&pool, 1, None, &work);
        assert!(start.elapsed() < Duration::from_secs(5), "the caller did not wait for the busy helper");
        assert_eq!(jobs.counts(), (20, 20), "the caller ran every job");
        // Released, the helper finds the offer closed and does not call the work.
        drop(unblock);
        pool.install(|| ());
        assert_eq!(jobs.calls.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn a_helpers_panic_reaches_the_caller_and_each_thread_has_its_seat() {
        let pool = pool();
        let caller = std::thread::current().id();
        let joined = AtomicBool::new(false);
        let work = |seat: usize| {
            let on_caller = std::thread::current().id() == caller;
            assert_eq!(seat, if on_caller { 0 } else { 1 }, "the caller sits at 0, the pool's one thread at 1");
            if on_caller {
                // Wait for the helper, so that it gets to the work.
                let start = Instant::now();
                while !joined.load(Ordering::Acquire) && start.elapsed() < Duration::from_secs(10) {
                    std::hint::spin_loop();
                }
            } else {
                joined.store(true, Ordering::Release);
                panic!("helper failed");
            }
        };
        let err = catch_unwind(AssertUnwindSafe(|| run(&pool, 1, None, &work))).unwrap_err();
        assert_eq!(err.downcast_ref::<&str>(), Some(&"helper failed"));
        // The pool survives its helper's panic.
        let jobs = Jobs::new(10);
        run(&pool, 1, None, &|_| jobs.drain(Duration::ZERO));
        assert_eq!(jobs.counts().0, 10);
    }

    #[test]
    fn helpers_poll_after_a_quick_return_and_stop_after_a_late_one() {
        let pool = pool();
        let free = |pool: &rayon::ThreadPool| {
            let t = Instant::now();
            pool.install(|| ());
            t.elapsed()
        };
        let mut w = Warm { spin: Duration::from_secs(2), ..Warm::default() };
        let step = |w: &mut Warm| {
            let jobs = Jobs::new(4);
            run(&pool, 1, Some(w), &|_| jobs.drain(Duration::from_millis(1)));
            assert_eq!(jobs.counts().0, 4);
        };
        step(&mut w);
        assert_eq!(w.polling(), 0, "no polling after a first step");
        step(&mut w);
        assert_eq!(w.polling(), 1, "a caller back within the polling time");
        // The poller takes the next step's offer and goes on polling after it.
        step(&mut w);
        assert_eq!(w.polling(), 1);
        // Left alone, it stops by itself after the polling time.
        assert!(free(&pool) < Duration::from_secs(10), "the poller stopped after its time");
        assert_eq!(w.polling(), 0);
        // A caller back late gets no polling.
        std::thread::sleep(Duration::from_millis(20));
        step(&mut w);
        assert_eq!(w.polling(), 0, "a caller back after the polling time");
    }
}
