//! `T` threads for one parallel step, the calling thread among them: [`Crew::run`] calls
//! `task(0)` on the caller and `task(t)` on persistent helper `t` (1 <= t < T), and returns when
//! all are done. [`Crew::share`] is for work that any thread may take: every thread that arrives
//! calls the task, which claims items until none are left, and a helper that has not started when
//! the caller's call returns is called off instead of waited for. So a helper that another job
//! has preempted costs its own share of the work at most, not the whole step.
//!
//! Why not a rayon pool: a pool's `install` from outside hands the work to `T` pool threads while
//! the caller waits, so `T` environments' steps keep `T + 1` threads busy, and on a host whose
//! cores other jobs share the waiting threads take turns from the working ones. Here the caller
//! works its own share, and every thread that waits spins for [`SPIN`] at most (a step's work is
//! hundreds of microseconds, so a longer spin only burns a core someone else could use) and then
//! parks until it is woken. Which thread runs a task has no effect on its arithmetic.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

/// The longest a waiting thread spins before it parks.
pub const SPIN: Duration = Duration::from_micros(20);

/// The type-erased task of one run, valid until the run's `pending` count reaches zero.
#[derive(Clone, Copy)]
struct Task(*const (dyn Fn(usize) + Sync + 'static));
// SAFETY: the pointee is `Sync` (shared by every thread of the run), and `run` keeps it alive and
// unmoved until every helper has reported it is done with it.
unsafe impl Send for Task {}

/// A helper's part in the current run (`Shared::claims`).
const IDLE: u8 = 0;
/// Posted, not yet taken: the helper may still take it, or the caller of a [`Crew::share`] may
/// call it off.
const POSTED: u8 = 1;
const RUNNING: u8 = 2;

struct Shared {
    /// Incremented by each run; a helper runs the task of every generation it has not yet run.
    generation: AtomicUsize,
    /// Per helper: [`IDLE`], [`POSTED`] or [`RUNNING`]; a helper runs the task only after it
    /// moved its own claim from `POSTED` to `RUNNING`.
    claims: Vec<std::sync::atomic::AtomicU8>,
    task: Mutex<Option<Task>>,
    /// Helpers still working on the current run.
    pending: AtomicUsize,
    panicked: AtomicBool,
    exit: AtomicBool,
    /// The thread that posted the current run, woken by the last helper to finish.
    caller: Mutex<Option<Thread>>,
}

/// A calling thread and `threads - 1` helpers (see the module docs).
pub struct Crew {
    shared: Arc<Shared>,
    helpers: Vec<JoinHandle<()>>,
    /// `!Sync`: one job slot, so one run at a time. No two threads can run through one crew, and
    /// a task (which must be `Sync`) cannot capture the crew to start a run inside a run.
    _one_at_a_time: std::marker::PhantomData<std::cell::Cell<()>>,
}

impl Crew {
    /// `threads` in all, the caller included (at least 1: then [`Crew::run`] is a plain call).
    pub fn new(threads: usize) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            generation: AtomicUsize::new(0),
            claims: (0..threads.max(1)).map(|_| std::sync::atomic::AtomicU8::new(IDLE)).collect(),
            task: Mutex::new(None),
            pending: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            exit: AtomicBool::new(false),
            caller: Mutex::new(None),
        });
        let mut helpers = Vec::new();
        for t in 1..threads.max(1) {
            let s = Arc::clone(&shared);
            helpers.push(std::thread::Builder::new().name(format!("bppo-env-{t}")).spawn(move || helper_loop(&s, t))?);
        }
        Ok(Self { shared, helpers, _one_at_a_time: std::marker::PhantomData })
    }

    /// Threads in all, the caller included.
    pub fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Calls `task(t)` once for every `t` in `0..threads()`, `task(0)` on this thread. A panic in
    /// any call is re-raised here after every call has ended.
    pub fn run(&self, task: &(dyn Fn(usize) + Sync)) {
        if self.helpers.is_empty() {
            return task(0);
        }
        self.post(task, false);
    }

    /// Calls `task(t)` on this thread (`t = 0`) and on every helper `t` that takes the run before
    /// this thread's call has returned; the others are called off. `task` must therefore hand out
    /// its work to whichever calls arrive (a shared counter of items), and this thread's call must
    /// not return before every item has been taken. A panic in any call is re-raised here after
    /// every started call has ended.
    pub fn share(&self, task: &(dyn Fn(usize) + Sync)) {
        if self.helpers.is_empty() {
            return task(0);
        }
        self.post(task, true);
    }

    fn post(&self, task: &(dyn Fn(usize) + Sync), call_off: bool) {
        let s = &*self.shared;
        // SAFETY: only the lifetime is erased; the wait below outlives every helper's use of the
        // task (each decrements `pending` after its call returns), also when this thread's call
        // panics.
        let erased: *const (dyn Fn(usize) + Sync + 'static) = unsafe { std::mem::transmute(task) };
        *s.task.lock().unwrap_or_else(|e| e.into_inner()) = Some(Task(erased));
        *s.caller.lock().unwrap_or_else(|e| e.into_inner()) = Some(std::thread::current());
        s.panicked.store(false, Ordering::Relaxed);
        s.pending.store(self.helpers.len(), Ordering::Relaxed);
        for claim in &s.claims[1..] {
            claim.store(POSTED, Ordering::Relaxed);
        }
        s.generation.fetch_add(1, Ordering::Release);
        for h in &self.helpers {
            h.thread().unpark();
        }
        let mine = catch_unwind(AssertUnwindSafe(|| task(0)));
        if call_off {
            // A helper that has not taken the run never will: it finds its claim IDLE, and its
            // part of `pending` is counted off here.
            for claim in &s.claims[1..] {
                if claim.compare_exchange(POSTED, IDLE, Ordering::AcqRel, Ordering::Acquire).is_ok() {
                    s.pending.fetch_sub(1, Ordering::AcqRel);
                }
            }
        }
        let start = Instant::now();
        while s.pending.load(Ordering::Acquire) != 0 {
            if start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                // The last helper unparks this thread after its decrement; a token left by an
                // earlier run only makes one extra pass of this loop.
                std::thread::park();
            }
        }
        *s.task.lock().unwrap_or_else(|e| e.into_inner()) = None;
        if let Err(p) = mine {
            resume_unwind(p);
        }
        if s.panicked.load(Ordering::Relaxed) {
            panic!("a helper thread of the vector environment panicked");
        }
    }
}

fn helper_loop(s: &Shared, t: usize) {
    let mut seen = 0;
    loop {
        let start = Instant::now();
        let generation = loop {
            if s.exit.load(Ordering::Acquire) {
                return;
            }
            let g = s.generation.load(Ordering::Acquire);
            if g != seen {
                break g;
            }
            if start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                // `unpark` before `park` makes `park` return at once, so no post is missed.
                std::thread::park();
            }
        };
        seen = generation;
        // Called off (or already run, when this helper took a later run than the generation it
        // read): nothing to do, and the poster has counted this helper off.
        if s.claims[t].compare_exchange(POSTED, RUNNING, Ordering::AcqRel, Ordering::Acquire).is_err() {
            continue;
        }
        let task = *s.task.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(Task(f)) = task {
            // SAFETY: the poster keeps the task alive until `pending` reaches zero, which this
            // helper's decrement below is part of (a run is never called off once taken).
            if catch_unwind(AssertUnwindSafe(|| unsafe { (*f)(t) })).is_err() {
                s.panicked.store(true, Ordering::Relaxed);
            }
        }
        s.claims[t].store(IDLE, Ordering::Release);
        if s.pending.fetch_sub(1, Ordering::AcqRel) == 1
            && let Some(caller) = s.caller.lock().unwrap_or_else(|e| e.into_inner()).as_ref()
        {
            caller.unpark();
        }
    }
}

impl Drop for Crew {
    fn drop(&mut self) {
        self.shared.exit.store(true, Ordering::Release);
        for h in self.helpers.drain(..) {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    #[test]
    fn every_index_runs_once_per_run_and_index_zero_on_the_caller() {
        for threads in 1..=4 {
            let crew = Crew::new(threads).unwrap();
            let here = std::thread::current().id();
            for round in 0..300u64 {
                let hits: Vec<AtomicU64> = (0..threads).map(|_| AtomicU64::new(0)).collect();
                let zero_here = AtomicBool::new(false);
                crew.run(&|t| {
                    hits[t].fetch_add(round + 1, Ordering::Relaxed);
                    if t == 0 {
                        zero_here.store(std::thread::current().id() == here, Ordering::Relaxed);
                    }
                });
                assert!(
                    hits.iter().all(|h| h.load(Ordering::Relaxed) == round + 1),
                    "{threads} threads, round {round}"
                );
                assert!(zero_here.load(Ordering::Relaxed), "task 0 runs on the caller");
                if round == 150 {
                    std::thread::sleep(Duration::from_millis(2)); // helpers park, must still wake
                }
            }
        }
    }

    #[test]
    fn panics_are_reraised_after_every_task_ended_and_the_crew_survives() {
        let crew = Crew::new(3).unwrap();
        let ended = AtomicUsize::new(0);
        let r = catch_unwind(AssertUnwindSafe(|| {
            crew.run(&|t| {
                if t == 2 {
                    panic!("boom");
                }
                std::thread::sleep(Duration::from_millis(5));
                ended.fetch_add(1, Ordering::Relaxed);
            })
        }));
        assert!(r.is_err());
        assert_eq!(ended.load(Ordering::Relaxed), 2, "the other tasks finished before the panic surfaced");
        let n = AtomicUsize::new(0);
        crew.run(&|_| {
            n.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(n.load(Ordering::Relaxed), 3);
    }

    #[test]
    fn a_shared_run_takes_every_item_once_and_never_waits_for_a_helper_that_is_away() {
        for threads in 1..=3 {
            let crew = Crew::new(threads).unwrap();
            for round in 0..400usize {
                let items = 1 + round % 7;
                let next = AtomicUsize::new(0);
                let done: Vec<AtomicU64> = (0..items).map(|_| AtomicU64::new(0)).collect();
                crew.share(&|_| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= items {
                            break;
                        }
                        done[i].fetch_add(1, Ordering::Relaxed);
                    }
                });
                assert!(done.iter().all(|d| d.load(Ordering::Relaxed) == 1), "{threads} threads, round {round}");
            }
        }
        // A helper that sleeps inside its part does not hold up a run it never took: the caller
        // takes all items when the helper is away; a run the helper took is waited for.
        let crew = Crew::new(2).unwrap();
        let next = AtomicUsize::new(0);
        let by_caller = AtomicUsize::new(0);
        let here = std::thread::current().id();
        for _ in 0..50 {
            next.store(0, Ordering::Relaxed);
            crew.share(&|_| {
                while next.fetch_add(1, Ordering::Relaxed) < 2 {
                    if std::thread::current().id() == here {
                        by_caller.fetch_add(1, Ordering::Relaxed);
                    } else {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                }
            });
        }
        assert!(by_caller.load(Ordering::Relaxed) >= 50, "the caller works every run");
    }
}
