//! The server's batches: opaque ids, the env limit, and idle expiry.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tonic::Status;

use crate::batch::{BatchEnv, Threads};
use crate::rng::splitmix64;
use crate::tasks::TaskConfig;

/// One batch held by the server.
pub struct Entry {
    pub id: String,
    pub task: &'static str,
    pub num_envs: usize,
    /// Its steps run on the async worker (`steps_inline`).
    pub inline_step: bool,
    env: Mutex<BatchEnv>,
    last_used: Mutex<Instant>,
}

impl Entry {
    /// Locks the batch for a call and marks it used.
    pub fn lock(&self) -> MutexGuard<'_, BatchEnv> {
        self.touch();
        // A panic while stepping is a bug; the batch state is still structurally valid.
        self.env.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn touch(&self) {
        *self.last_used.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
    }

    pub fn idle(&self) -> Duration {
        self.last_used.lock().unwrap_or_else(|e| e.into_inner()).elapsed()
    }
}

/// All batches, with the limits.
pub struct Registry {
    batches: Mutex<HashMap<String, Arc<Entry>>>,
    /// Largest total number of instances over all batches.
    pub max_envs: usize,
    /// Batches unused for this long are freed.
    pub idle_timeout: Duration,
    /// Largest message the server sends or accepts [bytes]: batches whose step responses would
    /// exceed it are refused at creation.
    pub max_message_bytes: usize,
    pool: Arc<rayon::ThreadPool>,
    counter: AtomicU64,
    salt: u64,
}

impl Registry {
    pub fn new(max_envs: usize, idle_timeout: Duration, threads: usize) -> Self {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .thread_name(|i| format!("driveline-physics-{i}"))
            .build()
            .unwrap_or_else(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("one thread"));
        let mut seed =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(7, |d| d.as_nanos() as u64);
        Self {
            batches: Mutex::new(HashMap::new()),
            max_envs,
            idle_timeout,
            max_message_bytes: usize::MAX,
            pool: Arc::new(pool),
            counter: AtomicU64::new(1),
            salt: splitmix64(&mut seed),
        }
    }

    /// The same registry with a message-size limit (see [`Registry::max_message_bytes`]).
    pub fn with_max_message_bytes(mut self, bytes: usize) -> Self {
        self.max_message_bytes = bytes;
        self
    }

    fn map(&self) -> MutexGuard<'_, HashMap<String, Arc<Entry>>> {
        self.batches.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Instances held in all batches.
    pub fn total_envs(&self) -> usize {
        self.map().values().map(|e| e.num_envs).sum()
    }

    /// Creates a batch within the env limit.
    pub fn create(&self, cfg: TaskConfig, num_envs: usize, seed: Option<u64>) -> Result<Arc<Entry>, Status> {
        if num_envs == 0 {
            return Err(Status::invalid_argument("num_envs must be at least 1"));
        }
        // A step response holds, per instance, observations (and final observations) as f32,
        // the reward, two flags and the info row: refuse a batch that could never be stepped.
        let obs_dim = crate::tasks::channels(cfg.task.family, cfg.observe).len();
        let per_env = 2 * 4 * obs_dim + 8 + 3 + 8 * crate::batch::INFO_LEN;
        let bytes = num_envs.saturating_mul(per_env).saturating_add(1024);
        if bytes > self.max_message_bytes {
            return Err(Status::resource_exhausted(format!(
                "num_envs {num_envs}: a step response would take about {bytes} bytes, above the server's message limit of {} bytes (--max-message-mib); ask for at most {} instances",
                self.max_message_bytes,
                self.max_message_bytes.saturating_sub(1024) / per_env
            )));
        }
        let mut map = self.map();
        let held: usize = map.values().map(|e| e.num_envs).sum();
        if held + num_envs > self.max_envs {
            return Err(Status::resource_exhausted(format!(
                "num_envs {num_envs}: the server holds {held} of at most {} instances (--max-envs); close batches or ask for fewer",
                self.max_envs
            )));
        }
        let task = cfg.task.name();
        let env = BatchEnv::from_config(cfg, num_envs, seed, Threads::Shared(self.pool.clone()))
            .map_err(super::status::env_status)?;
        let mut n = self.counter.fetch_add(1, Ordering::Relaxed) ^ self.salt;
        let id = format!("b-{:016x}", splitmix64(&mut n));
        let entry = Arc::new(Entry {
            id: id.clone(),
            task,
            num_envs,
            inline_step: super::steps_inline(&env),
            env: Mutex::new(env),
            last_used: Mutex::new(Instant::now()),
        });
        map.insert(id, entry.clone());
        Ok(entry)
    }

    /// The batch called `id`.
    pub fn get(&self, id: &str) -> Result<Arc<Entry>, Status> {
        self.map().get(id).cloned().ok_or_else(|| {
            Status::not_found(format!(
                "batch_id {id:?}: no such batch (closed, expired after the idle timeout, or never created)"
            ))
        })
    }

    /// Frees the batch called `id`.
    pub fn close(&self, id: &str) -> Result<(), Status> {
        let entry =
            self.map().remove(id).ok_or_else(|| Status::not_found(format!("batch_id {id:?}: no such batch")))?;
        release(entry);
        Ok(())
    }

    /// Every batch, sorted by id.
    pub fn list(&self) -> Vec<Arc<Entry>> {
        let mut v: Vec<_> = self.map().values().cloned().collect();
        v.sort_by(|a, b| a.id.cmp(&b.id));
        v
    }

    /// Frees batches idle for longer than the timeout and not in use; returns how many.
    pub fn expire(&self) -> usize {
        let mut expired = Vec::new();
        {
            let mut map = self.map();
            map.retain(|_, e| {
                let keep = e.idle() < self.idle_timeout || e.env.try_lock().is_err();
                if !keep {
                    expired.push(e.clone());
                }
                keep
            });
        }
        let n = expired.len();
        expired.into_iter().for_each(release);
        n
    }
}

/// Drops a removed batch (outside the registry lock) and returns the freed memory to the OS: a
/// batch's many per-instance allocations are spread over the allocator's per-thread arenas,
/// which glibc otherwise keeps, so the server's memory would ratchet up batch after batch.
fn release(entry: Arc<Entry>) {
    let last = Arc::strong_count(&entry) == 1;
    drop(entry);
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if last {
        // SAFETY: malloc_trim only walks the allocator's own free lists.
        unsafe {
            libc::malloc_trim(0);
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = last;
}
