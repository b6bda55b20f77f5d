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
//!
//! The protocol (post, take, call-off, park and unpark, panics, exit) is model-checked with
//! `loom`: `RUSTFLAGS="--cfg loom" cargo test -p envs --lib loom` (run by `cargo xtask test`).

use std::any::Any;
use std::cell::Cell;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::time::{Duration, Instant};

use crate::sync::{Arc, AtomicBool, AtomicU8, AtomicUsize, Mutex, Ordering, still_spinning, thread};

/// The longest a waiting thread spins before it parks.
pub const SPIN: Duration = Duration::from_micros(20);

/// What a panicking call unwinds with.
type Payload = Box<dyn Any + Send + 'static>;

/// The type-erased task of one run, valid until the run's `pending` count reaches zero.
#[derive(Clone, Copy)]
struct Task(*const (dyn Fn(usize) + Sync + 'static));
// SAFETY: the pointee is `Sync` (shared by every thread of the run), and `post` keeps it alive and
// unmoved until every helper that took the run has reported it is done with it.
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
    claims: Vec<AtomicU8>,
    /// The current run's task and number (its generation).
    task: Mutex<Option<(Task, usize)>>,
    /// Helpers still working on the current run.
    pending: AtomicUsize,
    /// The payloads of the helpers' calls that panicked in the current run. A helper hands its
    /// payload over instead of dropping it: a payload whose drop panics would end the helper
    /// before it reports, and the caller would wait for it forever.
    panics: Mutex<Vec<Payload>>,
    exit: AtomicBool,
    /// The thread that posted a run and the run's number, woken by the last helper to finish that
    /// run. The caller clears it once the run is done, so an unpark never reaches it after the
    /// run has returned (see [`Crew::share`]'s wait).
    caller: Mutex<Option<(thread::Thread, usize)>>,
}

/// A calling thread and `threads - 1` helpers (see the module docs).
pub struct Crew {
    shared: Arc<Shared>,
    helpers: Vec<thread::JoinHandle<()>>,
    /// Set while a run is in progress. A run started inside a run would post claims that the
    /// outer run's helpers still use and count them off, so the outer run would return while a
    /// helper still runs its task on a dead frame: refused. The `Cell` also makes the crew
    /// `!Sync`, so no two threads run through one crew (a task, which must be `Sync`, cannot
    /// capture it; a `thread_local!` can reach it, which is what this flag catches).
    in_run: Cell<bool>,
}

/// The helper threads' bodies, as [`Crew::new`] hands them to the spawner.
type HelperBody = Box<dyn FnOnce() + Send + 'static>;

impl Crew {
    /// `threads` in all, the caller included (at least 1: then [`Crew::run`] is a plain call).
    /// When a helper cannot be started, the ones already started are stopped before the error
    /// returns.
    pub fn new(threads: usize) -> std::io::Result<Self> {
        Self::with_spawner(threads, |builder, body| builder.spawn(body))
    }

    fn with_spawner(
        threads: usize,
        mut spawn: impl FnMut(thread::Builder, HelperBody) -> std::io::Result<thread::JoinHandle<()>>,
    ) -> std::io::Result<Self> {
        let threads = threads.max(1);
        let shared = Arc::new(Shared {
            generation: AtomicUsize::new(0),
            claims: (0..threads).map(|_| AtomicU8::new(IDLE)).collect(),
            task: Mutex::new(None),
            pending: AtomicUsize::new(0),
            // Room for every helper's payload, so that a panicking helper does not allocate.
            panics: Mutex::new(Vec::with_capacity(threads)),
            exit: AtomicBool::new(false),
            caller: Mutex::new(None),
        });
        let mut crew = Self { shared, helpers: Vec::with_capacity(threads - 1), in_run: Cell::new(false) };
        for t in 1..threads {
            let s = Arc::clone(&crew.shared);
            let builder = thread::Builder::new().name(format!("bppo-env-{t}"));
            // On an error `crew` is dropped here, and its `Drop` stops the helpers started so far.
            crew.helpers.push(spawn(builder, Box::new(move || helper_loop(&s, t)))?);
        }
        Ok(crew)
    }

    /// Threads in all, the caller included.
    pub fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Calls `task(t)` once for every `t` in `0..threads()`, `task(0)` on this thread. A panic in
    /// any call is re-raised here, with its own payload, after every call has ended.
    ///
    /// # Panics
    /// When called from inside a run on the same crew (through a `thread_local!`, say), whatever
    /// the number of threads.
    pub fn run(&self, task: &(dyn Fn(usize) + Sync)) {
        self.post(task, false);
    }

    /// Calls `task(t)` on this thread (`t = 0`) and on every helper `t` that takes the run before
    /// this thread's call has returned; the others are called off. `task` must therefore hand out
    /// its work to whichever calls arrive (a shared counter of items), and this thread's call must
    /// not return before every item has been taken. A panic in any call is re-raised here, with
    /// its own payload, after every started call has ended.
    ///
    /// # Panics
    /// As [`Crew::run`], when called from inside a run on the same crew.
    pub fn share(&self, task: &(dyn Fn(usize) + Sync)) {
        self.post(task, true);
    }

    fn post(&self, task: &(dyn Fn(usize) + Sync), call_off: bool) {
        // Refused before anything is posted, so the outer run goes on untouched; with one thread
        // as well, so that nesting fails the same way for every thread count.
        assert!(!self.in_run.replace(true), "Crew::run or Crew::share called from inside a run on the same crew");
        struct Leave<'a>(&'a Cell<bool>);
        impl Drop for Leave<'_> {
            fn drop(&mut self) {
                self.0.set(false);
            }
        }
        let _leave = Leave(&self.in_run);
        if self.helpers.is_empty() {
            return task(0);
        }
        let s = &*self.shared;
        // SAFETY: only the lifetime is erased; the wait below outlives every helper's use of the
        // task (each decrements `pending` after its call returns), also when this thread's call
        // panics, and no other run can start on this crew before it ends (`in_run`).
        let erased: *const (dyn Fn(usize) + Sync + 'static) = unsafe { std::mem::transmute(task) };
        // Only this thread writes the generation.
        let run = s.generation.load(Ordering::Relaxed).wrapping_add(1);
        *s.task.lock().unwrap_or_else(|e| e.into_inner()) = Some((Task(erased), run));
        *s.caller.lock().unwrap_or_else(|e| e.into_inner()) = Some((thread::current(), run));
        s.pending.store(self.helpers.len(), Ordering::Relaxed);
        for claim in &s.claims[1..] {
            // Release, paired with the helper's Acquire when it takes the claim: a helper called
            // off in an earlier run may take this run through its claim having read only that
            // earlier generation, and must then see this run's task and `pending`, or its
            // decrement could come before the store above and be overwritten by it.
            claim.store(POSTED, Ordering::Release);
        }
        s.generation.store(run, Ordering::Release);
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
            if still_spinning(start, SPIN) {
                std::hint::spin_loop();
            } else {
                // The last helper unparks this thread after its decrement.
                thread::park();
            }
        }
        // The last helper unparks the caller it finds here, under this lock, after its decrement;
        // cleared here, an unpark of this run reaches this thread before the run returns or not at
        // all (a later one would land in whatever this thread waits on next, which `std`
        // tolerates but a model checker's `join` does not).
        *s.caller.lock().unwrap_or_else(|e| e.into_inner()) = None;
        *s.task.lock().unwrap_or_else(|e| e.into_inner()) = None;
        let mut theirs = std::mem::take(&mut *s.panics.lock().unwrap_or_else(|e| e.into_inner())).into_iter();
        // This thread's own panic first, else the first helper's; any other is dropped here.
        let first = match mine {
            Err(p) => Some(p),
            Ok(()) => theirs.next(),
        };
        theirs.for_each(drop_quietly);
        if let Some(p) = first {
            resume_unwind(p);
        }
    }
}

/// Drops a panic payload without letting a panic of its own `drop` escape (that panic's payload
/// is leaked rather than dropped in turn).
fn drop_quietly(payload: Payload) {
    if let Err(from_drop) = catch_unwind(AssertUnwindSafe(move || drop(payload))) {
        std::mem::forget(from_drop);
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
            if still_spinning(start, SPIN) {
                std::hint::spin_loop();
            } else {
                // `unpark` before `park` makes `park` return at once, so no post is missed.
                thread::park();
            }
        };
        seen = generation;
        // Called off (or already run, when this helper took a later run than the generation it
        // read): nothing to do, and the poster has counted this helper off.
        if s.claims[t].compare_exchange(POSTED, RUNNING, Ordering::AcqRel, Ordering::Acquire).is_err() {
            continue;
        }
        let task = *s.task.lock().unwrap_or_else(|e| e.into_inner());
        let run = task.map(|(_, run)| run);
        if let Some((Task(f), _)) = task {
            // SAFETY: the poster keeps the task alive until `pending` reaches zero, which this
            // helper's decrement below is part of (a run is never called off once taken).
            if let Err(payload) = catch_unwind(AssertUnwindSafe(|| unsafe { (*f)(t) })) {
                s.panics.lock().unwrap_or_else(|e| e.into_inner()).push(payload);
            }
        }
        s.claims[t].store(IDLE, Ordering::Release);
        if s.pending.fetch_sub(1, Ordering::AcqRel) == 1
            && let Some((caller, waiting_for)) = s.caller.lock().unwrap_or_else(|e| e.into_inner()).as_ref()
            && Some(*waiting_for) == run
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

#[cfg(all(test, not(loom)))]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;
    use std::sync::mpsc;

    static_assertions::assert_impl_all!(Crew: Send);
    static_assertions::assert_not_impl_any!(Crew: Sync);

    /// Runs `f` on a thread of its own and fails when it has not finished within 30 s (a hang).
    fn within_30s<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(f());
        });
        rx.recv_timeout(Duration::from_secs(30)).unwrap_or_else(|_| panic!("{what}: no answer within 30 s"))
    }

    fn message(payload: &Payload) -> String {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_default()
    }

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
    /// The shape that once returned from the outer run while its helper still read the outer
    /// frame, then crashed: a crew in a `thread_local!`, reached again from inside `task(0)`.
    #[test]
    fn a_run_started_inside_a_run_through_a_thread_local_is_refused() {
        thread_local! {
            static CREW: Crew = Crew::new(2).unwrap();
        }
        let (refused, why, helper_finished_first, after) = within_30s("a nested share", || {
            let outcome = CREW.with(|crew| {
                let frame: Vec<u64> = (0..1000).collect();
                let helper_started = AtomicBool::new(false);
                let helper_finished = AtomicBool::new(false);
                let nested = catch_unwind(AssertUnwindSafe(|| {
                    crew.share(&|t| {
                        if t == 0 {
                            let since = Instant::now();
                            while !helper_started.load(Ordering::Acquire) && since.elapsed() < Duration::from_secs(10) {
                                std::thread::yield_now();
                            }
                            CREW.with(|same| same.share(&|_| ()));
                        } else {
                            helper_started.store(true, Ordering::Release);
                            std::thread::sleep(Duration::from_millis(50));
                            assert_eq!(frame.iter().sum::<u64>(), 499_500);
                            helper_finished.store(true, Ordering::Release);
                        }
                    })
                }));
                let finished = helper_finished.load(Ordering::Acquire);
                let why = nested.as_ref().err().map(message).unwrap_or_default();
                (nested.is_err(), why, finished)
            });
            let n = AtomicUsize::new(0);
            CREW.with(|crew| {
                crew.run(&|_| {
                    n.fetch_add(1, Ordering::Relaxed);
                })
            });
            (outcome.0, outcome.1, outcome.2, n.load(Ordering::Relaxed))
        });
        assert!(refused, "a share inside a share on the same crew must panic");
        assert!(why.contains("inside a run"), "the refusal says what happened: {why:?}");
        assert!(helper_finished_first, "the outer share returned before its helper had finished");
        assert_eq!(after, 2, "the crew runs again after the refusal");
        // One thread: the same refusal, so nesting does not depend on the thread count.
        thread_local! {
            static ALONE: Crew = Crew::new(1).unwrap();
        }
        let r = catch_unwind(AssertUnwindSafe(|| ALONE.with(|c| c.run(&|_| ALONE.with(|same| same.run(&|_| ()))))));
        assert!(r.is_err(), "a nested run on a crew of one thread is refused as well");
    }

    /// A payload whose `drop` panics, as a helper's panic.
    struct PanicsOnDrop;
    impl Drop for PanicsOnDrop {
        fn drop(&mut self) {
            panic!("a panic payload that panics when dropped");
        }
    }

    #[test]
    fn a_helpers_panic_reaches_the_caller_with_its_own_payload() {
        within_30s("a helper's panic", || {
            let crew = Crew::new(3).unwrap();
            let r = catch_unwind(AssertUnwindSafe(|| {
                crew.run(&|t| {
                    if t == 2 {
                        panic!("helper {t} failed");
                    }
                })
            }));
            assert_eq!(message(&r.unwrap_err()), "helper 2 failed", "the helper's own message");
            // The helper used to drop this payload before reporting, and died in its drop.
            let r = catch_unwind(AssertUnwindSafe(|| {
                crew.share(&|t| {
                    if t != 0 {
                        std::panic::panic_any(PanicsOnDrop);
                    }
                    std::thread::sleep(Duration::from_millis(2));
                })
            }));
            if let Err(payload) = r {
                assert!(payload.is::<PanicsOnDrop>(), "the helper's payload itself: {:?}", message(&payload));
                std::mem::forget(payload);
            }
            let r = catch_unwind(AssertUnwindSafe(|| crew.run(&|_| std::panic::panic_any(PanicsOnDrop))));
            let payload = r.unwrap_err();
            assert!(payload.is::<PanicsOnDrop>());
            std::mem::forget(payload);
            // The caller's own panic wins; the helpers' payloads are disposed of without a second one.
            let r = catch_unwind(AssertUnwindSafe(|| {
                crew.run(&|t| {
                    if t == 0 {
                        panic!("the caller failed");
                    }
                    std::panic::panic_any(PanicsOnDrop);
                })
            }));
            assert_eq!(message(&r.unwrap_err()), "the caller failed");
            let n = AtomicUsize::new(0);
            crew.run(&|_| {
                n.fetch_add(1, Ordering::Relaxed);
            });
            assert_eq!(n.load(Ordering::Relaxed), 3, "the crew survives");
        });
    }

    #[test]
    fn a_failed_spawn_stops_the_helpers_already_started() {
        let exited = std::sync::Arc::new(AtomicUsize::new(0));
        let counted = std::sync::Arc::clone(&exited);
        let mut spawned = 0;
        let result = within_30s("a crew whose second helper cannot start", move || {
            Crew::with_spawner(4, |builder, body| {
                spawned += 1;
                if spawned == 3 {
                    return Err(std::io::Error::other("no more threads"));
                }
                let counted = std::sync::Arc::clone(&counted);
                builder.spawn(move || {
                    body();
                    counted.fetch_add(1, Ordering::SeqCst);
                })
            })
            .map(|_| ())
        });
        assert!(result.is_err());
        assert_eq!(exited.load(Ordering::SeqCst), 2, "both helpers started before the failure have exited");
    }
}

/// The crew's protocol under loom: every interleaving of the caller and its helpers (with a bound
/// on preemptions, `LOOM_MAX_PREEMPTIONS`, 4 unless set), with loom's atomics, mutexes, park and
/// unpark. Each model ends by dropping the crew, so exit on drop is checked in every one.
#[cfg(all(test, loom))]
mod loom_tests {
    use super::*;

    /// Runs `f` under loom and returns the number of interleavings it explored.
    fn check(f: impl Fn() + Sync + Send + 'static) -> usize {
        let mut builder = loom::model::Builder::new();
        builder.preemption_bound = builder.preemption_bound.or(Some(4));
        let explored = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let counter = std::sync::Arc::clone(&explored);
        builder.check(move || {
            counter.fetch_add(1, Ordering::Relaxed);
            f()
        });
        let n = explored.load(Ordering::Relaxed);
        eprintln!("loom explored {n} interleavings");
        assert!(n > 1, "loom explored a single interleaving: the model has nothing to check");
        n
    }

    /// Silences the panics these models raise on purpose (one per explored execution).
    fn quiet_expected_panics() {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            let default = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                let expected = info.payload().downcast_ref::<&str>().is_some_and(|m| m.starts_with("expected:"));
                if !expected {
                    default(info)
                }
            }));
        });
    }

    #[test]
    fn loom_run_calls_every_index_once_per_run() {
        check(|| {
            let crew = Crew::new(2).unwrap();
            for _ in 0..2 {
                let hits = [AtomicUsize::new(0), AtomicUsize::new(0)];
                crew.run(&|t| {
                    hits[t].fetch_add(1, Ordering::Relaxed);
                });
                assert_eq!([hits[0].load(Ordering::Relaxed), hits[1].load(Ordering::Relaxed)], [1, 1]);
            }
        });
    }

    /// Two runs: in the first the helper takes the run or is called off; in the second it may
    /// take the run through its claim having read only the first run's generation.
    #[test]
    fn loom_share_takes_every_item_once_across_call_offs() {
        check(|| {
            let crew = Crew::new(2).unwrap();
            for _ in 0..2 {
                let next = AtomicUsize::new(0);
                let done = [AtomicUsize::new(0), AtomicUsize::new(0)];
                crew.share(&|_| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= done.len() {
                            break;
                        }
                        done[i].fetch_add(1, Ordering::Relaxed);
                    }
                });
                assert_eq!([done[0].load(Ordering::Relaxed), done[1].load(Ordering::Relaxed)], [1, 1]);
            }
        });
    }

    #[test]
    fn loom_share_with_two_helpers() {
        check(|| {
            let crew = Crew::new(3).unwrap();
            let next = AtomicUsize::new(0);
            crew.share(&|_| while next.fetch_add(1, Ordering::Relaxed) < 2 {});
            assert!(next.load(Ordering::Relaxed) >= 3);
        });
    }

    #[test]
    fn loom_a_helpers_panic_is_reraised_after_every_call_ended() {
        quiet_expected_panics();
        check(|| {
            let crew = Crew::new(2).unwrap();
            let ended = AtomicUsize::new(0);
            let r = catch_unwind(AssertUnwindSafe(|| {
                crew.run(&|t| {
                    if t == 1 {
                        panic!("expected: helper");
                    }
                    ended.fetch_add(1, Ordering::Relaxed);
                })
            }));
            let payload = r.unwrap_err();
            assert_eq!(payload.downcast_ref::<&str>(), Some(&"expected: helper"));
            assert_eq!(ended.load(Ordering::Relaxed), 1);
            let n = AtomicUsize::new(0);
            crew.share(&|_| {
                n.fetch_add(1, Ordering::Relaxed);
            });
            assert!(n.load(Ordering::Relaxed) >= 1);
        });
    }
}
