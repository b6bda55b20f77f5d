//! A second thread for `update_threads = 2`: [`PairWorker::join`] runs one closure on the calling
//! thread and the other on a persistent helper thread, and returns when both are done.
//!
//! Why not `rayon::ThreadPool::join`: a join from outside the pool hands both closures to pool
//! threads that fall asleep during the serial parts of a minibatch (the loss), and whichever wakes
//! first often runs both halves; on a 2-core machine a fifth to a third of the joins of
//! a MyoLeg-size update ran serially. Here the caller runs `a` and the helper `b`, unless the
//! helper has not taken `b` by the time `a` is done: then the caller calls it off and runs `b`
//! itself, which is never later than waiting for a helper that has not started (on a host whose
//! cores other jobs share, a preempted helper would otherwise stall every join for a time slice).
//! Either thread, waiting for the other, spins and then parks: for [`SPIN`] while the cores are its
//! own, for [`SPIN_SHARED`] once it has been preempted ([`Contention`]). And where a minibatch
//! has been measured faster without the helper (cores that other jobs share), [`Pacer`] leaves it
//! out ([`UpdateThreads::pace`]). Which thread runs a closure has no effect on its arithmetic, so
//! results are the same as with one thread.
//!
//! The join protocol (post, take, call-off, nested refusal, panics, exit) is model-checked with
//! `loom`: `RUSTFLAGS="--cfg loom" cargo test -p nn --lib loom` (run by `cargo xtask test`).

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::time::{Duration, Instant};

use crate::sync::{Arc, AtomicBool, AtomicU8, Mutex, Ordering, still_spinning, thread};

/// What a panicking closure unwinds with.
type Payload = Box<dyn Any + Send + 'static>;

const IDLE: u8 = 0;
/// Posted, not yet taken: the helper may take it (moving it to [`RUNNING`]), or the caller, done
/// with its own half, may call it off (moving it back to [`IDLE`]).
const POSTED: u8 = 1;
const DONE: u8 = 2;
const PANICKED: u8 = 3;
const EXIT: u8 = 4;
const RUNNING: u8 = 5;

/// How long a waiting thread (the helper between jobs, the caller for the helper's half) spins
/// before it parks on cores nobody else wants: longer than the serial gaps between the joins of one
/// minibatch. Measured (BENCHMARKS.md, "Vector environments and threads"): 50 us cost a quiet
/// host's Dog-Stand run about a sixth of its speed, the helper parking between joins.
pub const SPIN: Duration = Duration::from_millis(2);

/// The spin of a thread that has been preempted lately ([`Contention`]): on a core another job
/// wants, a spinning waiter takes that job's time slice and keeps the core from going idle, which
/// is when the kernel would move a runnable thread (ours or the other job's) onto it.
pub const SPIN_SHARED: Duration = Duration::from_micros(20);

/// How often a waiting thread reads its count of involuntary context switches, and the window in
/// which two preemptions mean a shared host (and keep it at [`SPIN_SHARED`] for as long again).
const LOOK_EVERY: Duration = Duration::from_millis(1);
const SHARED_FOR: Duration = Duration::from_millis(50);

/// Whether the cores are shared, as one thread sees it: the kernel preempted this thread (its count
/// of involuntary context switches grew) twice within `SHARED_FOR`. A quiet host's occasional
/// kernel work preempts a thread far less often than a competing job's time slices do, and
/// parking does not count, so a host where only this process runs stays at [`SPIN`].
#[derive(Clone, Copy, Debug)]
pub struct Contention {
    looked: Option<Instant>,
    preemptions: u64,
    last_preempted: Option<Instant>,
    shared_until: Option<Instant>,
}

impl Contention {
    pub const fn new() -> Self {
        Self { looked: None, preemptions: 0, last_preempted: None, shared_until: None }
    }

    /// How long to spin before parking, from the count as of at most `LOOK_EVERY` ago.
    pub fn spin(&mut self) -> Duration {
        let now = Instant::now();
        if self.looked.is_none_or(|t| now.duration_since(t) >= LOOK_EVERY) {
            if let Some(n) = involuntary_switches() {
                if self.looked.is_some() && n > self.preemptions {
                    let recent = self.last_preempted.is_some_and(|t| now.duration_since(t) < SHARED_FOR);
                    if recent || n - self.preemptions > 1 {
                        self.shared_until = Some(now + SHARED_FOR);
                    }
                    self.last_preempted = Some(now);
                }
                self.preemptions = n;
            }
            self.looked = Some(now);
        }
        if self.shared_until.is_some_and(|t| now < t) { SPIN_SHARED } else { SPIN }
    }
}

impl Default for Contention {
    fn default() -> Self {
        Self::new()
    }
}

/// The calling thread's involuntary context switches so far (`getrusage(RUSAGE_THREAD)`), where the
/// system counts them per thread.
#[cfg(target_os = "linux")]
fn involuntary_switches() -> Option<u64> {
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::uninit();
    // SAFETY: `usage` is a valid, writable `rusage`; RUSAGE_THREAD reads the calling thread's own
    // counters and needs nothing else. The value is read only when the call reports success.
    unsafe {
        if libc::getrusage(libc::RUSAGE_THREAD, usage.as_mut_ptr()) != 0 {
            return None;
        }
        u64::try_from(usage.assume_init().ru_nivcsw).ok()
    }
}

#[cfg(not(target_os = "linux"))]
fn involuntary_switches() -> Option<u64> {
    None
}

/// The type-erased job: a pointer to the caller's closure, valid until the caller sees `DONE`,
/// and the job's number.
struct Job(*mut (dyn FnMut() + Send + 'static), u64);
// SAFETY: the pointee is `Send`, and `join` keeps it alive and untouched until the helper is done.
unsafe impl Send for Job {}

struct Shared {
    state: AtomicU8,
    /// Whether the helper parks as soon as its job is done instead of spinning for the next one.
    rest_after: AtomicBool,
    job: Mutex<Option<Job>>,
    /// The payload of a job that panicked (state [`PANICKED`]), for the caller to re-raise. The
    /// helper hands it over instead of dropping it: a payload whose drop panics would end the
    /// helper before it reports, and the caller would wait for it forever.
    panic: Mutex<Option<Payload>>,
    /// The thread waiting for a job and the job's number, unparked by the helper when that job is
    /// done. The caller clears it once it has seen the job done, so an unpark never reaches it
    /// after its join has returned (see [`PairWorker::wait`]).
    caller: Mutex<Option<(thread::Thread, u64)>>,
}

/// One job slot, so one join at a time: `in_join` (a `Cell`, which also makes the type `!Sync`, so
/// no two threads can join through one worker) refuses a join started from inside another.
pub struct PairWorker {
    shared: Arc<Shared>,
    handle: Option<thread::JoinHandle<()>>,
    in_join: std::cell::Cell<bool>,
    /// Jobs posted so far; the number of the current one.
    posted: std::cell::Cell<u64>,
    /// The joining thread's view; the helper keeps its own.
    caller_contention: std::cell::Cell<Contention>,
}

impl PairWorker {
    pub fn new() -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            state: AtomicU8::new(IDLE),
            rest_after: AtomicBool::new(false),
            job: Mutex::new(None),
            panic: Mutex::new(None),
            caller: Mutex::new(None),
        });
        let s = Arc::clone(&shared);
        let handle = thread::Builder::new().name("bppo-update".into()).spawn(move || helper_loop(&s))?;
        Ok(Self {
            shared,
            handle: Some(handle),
            in_join: std::cell::Cell::new(false),
            posted: std::cell::Cell::new(0),
            caller_contention: std::cell::Cell::new(Contention::new()),
        })
    }

    /// Runs `a` here and `b` on the helper thread; returns when both have finished. A panic in
    /// either is re-raised here, with its own payload (`a`'s when both panic), after both have
    /// stopped. The helper then spins for the next job.
    ///
    /// # Panics
    /// When called from inside a join on the same worker (from `a`, or through a `thread_local!`).
    pub fn join<A: FnOnce(), B: FnOnce() + Send>(&self, a: A, b: B) {
        self.join_resting(a, b, false)
    }

    /// [`PairWorker::join`] after which the helper parks at once: for a join followed by work on
    /// other threads (the environments' steps), which a spinning helper would take a core from.
    pub fn join_then_rest<A: FnOnce(), B: FnOnce() + Send>(&self, a: A, b: B) {
        self.join_resting(a, b, true)
    }

    fn join_resting<A: FnOnce(), B: FnOnce() + Send>(&self, a: A, b: B, rest_after: bool) {
        // A second post would overwrite the job the helper may be running and be answered by its
        // DONE: refused before anything is posted.
        assert!(!self.in_join.replace(true), "PairWorker::join called from inside a join on the same worker");
        struct Leave<'a>(&'a std::cell::Cell<bool>);
        impl Drop for Leave<'_> {
            fn drop(&mut self) {
                self.0.set(false);
            }
        }
        let _leave = Leave(&self.in_join);
        self.shared.rest_after.store(rest_after, Ordering::Relaxed);
        let mut b = Some(b);
        let mut call_b = move || {
            if let Some(b) = b.take() {
                b()
            }
        };
        let ptr: *mut (dyn FnMut() + Send + '_) = &mut call_b;
        // SAFETY: the lifetime is erased only for the hand-over; we wait below until the helper has
        // finished with the closure (state DONE/PANICKED) before `call_b` goes out of scope, also
        // when `a` panics.
        let ptr: *mut (dyn FnMut() + Send + 'static) = unsafe { std::mem::transmute(ptr) };
        let number = self.posted.get().wrapping_add(1);
        self.posted.set(number);
        *self.shared.caller.lock().unwrap_or_else(|e| e.into_inner()) = Some((thread::current(), number));
        *self.shared.job.lock().unwrap_or_else(|e| e.into_inner()) = Some(Job(ptr, number));
        self.shared.state.store(POSTED, Ordering::Release);
        if let Some(h) = &self.handle {
            h.thread().unpark();
        }
        let ra = catch_unwind(AssertUnwindSafe(a));
        let called_off = self.shared.state.compare_exchange(POSTED, IDLE, Ordering::AcqRel, Ordering::Acquire).is_ok();
        let rb = if called_off {
            // The helper never takes a job it did not move to RUNNING itself, so `call_b` is ours.
            self.shared.job.lock().unwrap_or_else(|e| e.into_inner()).take();
            catch_unwind(AssertUnwindSafe(&mut call_b))
        } else {
            self.wait()
        };
        match (ra, rb) {
            (Err(p), rb) => {
                if let Err(q) = rb {
                    drop_quietly(q);
                }
                resume_unwind(p)
            }
            (Ok(()), Err(q)) => resume_unwind(q),
            (Ok(()), Ok(())) => {}
        }
    }

    /// Waits for the posted job; its panic's payload when it panicked.
    fn wait(&self) -> std::thread::Result<()> {
        let mut contention = self.caller_contention.get();
        let spin = contention.spin();
        self.caller_contention.set(contention);
        let start = Instant::now();
        loop {
            match self.shared.state.load(Ordering::Acquire) {
                state @ (DONE | PANICKED) => {
                    self.shared.state.store(IDLE, Ordering::Relaxed);
                    // The helper unparks the caller it finds here, under this lock, after storing
                    // the state just read; cleared here, an unpark of this job reaches this thread
                    // before the join returns or not at all (a later one would land in whatever
                    // this thread waits on next, which `std` tolerates but a model checker's
                    // `join` does not).
                    *self.shared.caller.lock().unwrap_or_else(|e| e.into_inner()) = None;
                    if state == DONE {
                        return Ok(());
                    }
                    let payload = self.shared.panic.lock().unwrap_or_else(|e| e.into_inner()).take();
                    return Err(payload.unwrap_or_else(|| Box::new("the update helper thread panicked")));
                }
                _ => {
                    if still_spinning(start, spin) {
                        std::hint::spin_loop();
                    } else {
                        // The helper unparks this thread once the job is done.
                        thread::park();
                    }
                }
            }
        }
    }
}

fn helper_loop(s: &Shared) {
    let mut contention = Contention::new();
    loop {
        let mut idle_since = Instant::now();
        let mut spin = !s.rest_after.load(Ordering::Relaxed);
        let mut spin_for = contention.spin();
        loop {
            match s.state.load(Ordering::Acquire) {
                // Taken unless the caller has called it off meanwhile.
                POSTED if s.state.compare_exchange(POSTED, RUNNING, Ordering::AcqRel, Ordering::Acquire).is_ok() => {
                    break;
                }
                EXIT => return,
                _ => {
                    if spin && still_spinning(idle_since, spin_for) {
                        std::hint::spin_loop();
                    } else {
                        // `unpark` before `park` makes `park` return at once, so no post is missed.
                        thread::park();
                        idle_since = Instant::now();
                        spin = true;
                        spin_for = contention.spin();
                    }
                }
            }
        }
        let job = s.job.lock().unwrap_or_else(|e| e.into_inner()).take();
        let number = job.as_ref().map(|j| j.1);
        let outcome = match job {
            // SAFETY: the poster keeps the closure alive until it sees DONE or PANICKED.
            Some(Job(f, _)) => catch_unwind(AssertUnwindSafe(|| unsafe { (*f)() })),
            None => Ok(()),
        };
        let state = match outcome {
            Ok(()) => DONE,
            Err(payload) => {
                *s.panic.lock().unwrap_or_else(|e| e.into_inner()) = Some(payload);
                PANICKED
            }
        };
        s.state.store(state, Ordering::Release);
        // Only the caller of this job, and only while it still waits for it (it clears the slot
        // under this lock once it has seen the state above).
        if let Some((caller, waiting_for)) = s.caller.lock().unwrap_or_else(|e| e.into_inner()).as_ref()
            && Some(*waiting_for) == number
        {
            caller.unpark();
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

impl Drop for PairWorker {
    fn drop(&mut self) {
        self.shared.state.store(EXIT, Ordering::Release);
        if let Some(h) = self.handle.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

#[cfg(all(test, not(loom)))]
mod tests {
    use super::*;

    static_assertions::assert_impl_all!(PairWorker: Send);
    static_assertions::assert_not_impl_any!(PairWorker: Sync);
    static_assertions::assert_impl_all!(UpdateThreads: Send);
    static_assertions::assert_not_impl_any!(UpdateThreads: Sync);

    fn message(payload: &Payload) -> String {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_default()
    }

    /// A payload whose `drop` panics.
    struct PanicsOnDrop;
    impl Drop for PanicsOnDrop {
        fn drop(&mut self) {
            panic!("a panic payload that panics when dropped");
        }
    }

    /// The helper used to drop a panic's payload before reporting, and died in a payload's drop
    /// that panicked, leaving the caller parked forever; and it reported every panic as its own.
    #[test]
    fn a_helpers_panic_reaches_the_caller_with_its_own_payload() {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let w = PairWorker::new().unwrap();
            let r = catch_unwind(AssertUnwindSafe(|| {
                w.join(|| std::thread::sleep(Duration::from_millis(20)), || panic!("b failed on the helper"))
            }));
            let first = message(&r.unwrap_err());
            let r = catch_unwind(AssertUnwindSafe(|| {
                w.join(|| std::thread::sleep(Duration::from_millis(20)), || std::panic::panic_any(PanicsOnDrop))
            }));
            let payload = r.unwrap_err();
            let bomb = payload.is::<PanicsOnDrop>();
            std::mem::forget(payload);
            // Both panic: `a`'s payload, and `b`'s disposed of without a second panic.
            let r = catch_unwind(AssertUnwindSafe(|| {
                w.join(
                    || {
                        std::thread::sleep(Duration::from_millis(20));
                        panic!("a failed")
                    },
                    || std::panic::panic_any(PanicsOnDrop),
                )
            }));
            let both = message(&r.unwrap_err());
            let mut after = 0;
            w.join(|| (), || after = 1);
            let _ = tx.send((first, bomb, both, after));
        });
        let (first, bomb, both, after) =
            rx.recv_timeout(Duration::from_secs(30)).expect("a join whose helper panicked never returned");
        assert_eq!(first, "b failed on the helper");
        assert!(bomb, "the payload of b's panic itself");
        assert_eq!(both, "a failed");
        assert_eq!(after, 1, "the helper survives");
    }

    /// Runs `n` minibatches through a pacer whose minibatches take `alone` or `with_helper` seconds
    /// per state; returns how many ran alone.
    fn pace(p: &mut Pacer, n: usize, alone: f64, with_helper: f64) -> usize {
        let mut ran_alone = 0;
        for _ in 0..n {
            let c = p.choose();
            ran_alone += usize::from(!c.with_helper);
            p.record(c, if c.with_helper { with_helper } else { alone });
        }
        ran_alone
    }

    #[test]
    fn the_pacer_keeps_the_helper_where_it_is_faster_and_tries_alone_less_and_less() {
        let mut p = Pacer::new();
        let alone = pace(&mut p, 5000, 1.9, 1.0);
        // Tries after 32, 64, ... 1024 minibatches, then every 1024.
        assert!((1..=10).contains(&alone), "{alone} of 5000 minibatches alone");
        assert!(p.with_helper, "the helper is held");
    }

    #[test]
    fn the_pacer_goes_alone_where_that_is_faster_and_comes_back_when_the_host_is_quiet() {
        let mut p = Pacer::new();
        assert_eq!(pace(&mut p, 1000, 1.9, 1.0), 5, "quiet: tries after 32, 64, 128, 256 and 512 more");
        // A busy process arrives: the helper's minibatches slow to 1.3, alone runs at quiet speed.
        let first = pace(&mut p, Pacer::TRY_EVERY_MAX as usize + 1, 1.0, 1.3);
        assert!(first > 0, "alone was tried within {} minibatches of the change", Pacer::TRY_EVERY_MAX);
        let loaded = pace(&mut p, 2000, 1.0, 1.3);
        assert!(loaded >= 1900, "{loaded} of 2000 loaded minibatches alone");
        // Quiet again: the helper is tried within the longest interval and kept.
        pace(&mut p, Pacer::TRY_EVERY_MAX as usize + 1, 1.9, 1.0);
        assert!(pace(&mut p, 1000, 1.9, 1.0) <= 1000 / Pacer::TRY_EVERY_MIN as usize);
    }

    #[test]
    fn a_minibatch_without_a_time_changes_nothing() {
        let mut p = Pacer::new();
        pace(&mut p, 100, 1.9, 1.0);
        let before = format!("{p:?}");
        let c = p.choose();
        p.record(c, f64::NAN);
        assert_eq!(format!("{p:?}"), before);
    }

    /// With the helper left out, a paced minibatch's joins run both closures on the caller.
    #[test]
    fn a_paced_minibatch_alone_runs_every_join_here() {
        let threads = UpdateThreads::new(2).unwrap();
        let here = std::thread::current().id();
        let mut alone = 0;
        for _ in 0..200 {
            let choice = threads.pacer.get().choose();
            let mut ids = (None, None);
            {
                let _paced = threads.pace(1);
                threads
                    .join(|| ids.0 = Some(std::thread::current().id()), || ids.1 = Some(std::thread::current().id()));
            }
            assert_eq!(ids.0, Some(here));
            if !choice.with_helper {
                alone += 1;
                assert_eq!(ids.1, Some(here), "a minibatch chosen alone posted a join to the helper");
            }
            assert!(!threads.alone.get(), "the flag is cleared after the minibatch");
        }
        assert!(alone >= 1, "the pacer tries alone after {} minibatches", Pacer::TRY_EVERY_MIN);
        let r = std::panic::catch_unwind(AssertUnwindSafe(|| {
            let _paced = threads.pace(1);
            panic!("inside")
        }));
        assert!(r.is_err());
        assert!(!threads.alone.get(), "a panic inside a paced minibatch clears the flag");
    }

    /// Before the guard, the inner join's post replaced the outer's job: one of the two `b`s never
    /// ran and the outer join waited forever (the watchdog below turns that into a failure).
    #[test]
    fn a_join_inside_a_join_is_refused_not_lost() {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let w = PairWorker::new().unwrap();
            let nested = catch_unwind(AssertUnwindSafe(|| {
                w.join(|| w.join(|| (), || ()), || std::thread::sleep(Duration::from_millis(20)))
            }));
            let mut after = 0;
            w.join(|| (), || after = 1);
            let _ = tx.send((nested.is_err(), after));
        });
        let (refused, after) =
            rx.recv_timeout(Duration::from_secs(30)).expect("a nested join deadlocked instead of being refused");
        assert!(refused, "a join started inside a join must panic");
        assert_eq!(after, 1, "the worker takes jobs again after the refusal");
    }

    /// With more busy threads than cores the kernel preempts this one, and it then spins short.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_preempted_thread_spins_short() {
        let stop = Arc::new(AtomicBool::new(false));
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let busy: Vec<_> = (0..cores)
            .map(|_| {
                let stop = Arc::clone(&stop);
                std::thread::spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        std::hint::spin_loop();
                    }
                })
            })
            .collect();
        struct Stop(Arc<AtomicBool>);
        impl Drop for Stop {
            fn drop(&mut self) {
                self.0.store(true, Ordering::Relaxed);
            }
        }
        let guard = Stop(Arc::clone(&stop));
        let mut c = Contention::new();
        assert_eq!(c.spin(), SPIN, "nothing seen yet");
        let started = Instant::now();
        let mut seen = false;
        while !seen && started.elapsed() < Duration::from_secs(20) {
            let t = Instant::now();
            while t.elapsed() < Duration::from_millis(5) {
                std::hint::spin_loop();
            }
            seen = c.spin() == SPIN_SHARED;
        }
        drop(guard);
        for b in busy {
            b.join().unwrap();
        }
        assert!(seen, "{} busy threads on {cores} cores never preempted this one", cores);
    }

    #[test]
    fn runs_both_halves_on_two_threads_and_reraises_panics() {
        let w = PairWorker::new().unwrap();
        let here = std::thread::current().id();
        for i in 0..200u64 {
            let (mut x, mut y, mut tb) = (0u64, 0u64, None);
            w.join(
                || x = i * 2,
                || {
                    y = i * 3;
                    tb = Some(std::thread::current().id());
                },
            );
            assert_eq!((x, y), (i * 2, i * 3));
            assert!(tb.is_some(), "b ran");
            if i == 100 {
                std::thread::sleep(Duration::from_millis(5)); // helper parks, must still wake
            }
        }
        // A helper told to rest parks at once and still takes the next job, rested or not; a
        // parked helper wakes later than an empty `a` ends, so the caller calls most of those
        // jobs off and runs them itself.
        let mut by_caller = 0;
        for i in 0..50u64 {
            let (mut y, mut tb) = (0, None);
            let post = |y: &mut u64, tb: &mut Option<std::thread::ThreadId>| {
                *y = i + 1;
                *tb = Some(std::thread::current().id());
            };
            if i % 2 == 0 {
                w.join_then_rest(|| (), || post(&mut y, &mut tb));
            } else {
                w.join(|| (), || post(&mut y, &mut tb));
            }
            assert_eq!(y, i + 1);
            by_caller += usize::from(tb == Some(here));
        }
        assert!(by_caller > 0, "no job was called off while the helper was parked");
        let r = catch_unwind(AssertUnwindSafe(|| w.join(|| (), || panic!("boom"))));
        assert!(r.is_err());
        // A `b` the caller took back panics on the caller: re-raised the same way.
        let r = catch_unwind(AssertUnwindSafe(|| w.join_then_rest(|| (), || panic!("boom"))));
        assert!(r.is_err());
        let mut z = 0;
        w.join(|| (), || z = 7);
        assert_eq!(z, 7, "the helper survives a panicking job");
    }
}

/// The update's threads: one (everything on the caller) or two (a [`PairWorker`] beside it).
/// Results never depend on which, nor on whether a minibatch ran with the helper ([`Pacer`]).
#[derive(Default)]
pub struct UpdateThreads {
    helper: Option<PairWorker>,
    pacer: std::cell::Cell<Pacer>,
    /// Set for a minibatch that [`UpdateThreads::pace`] runs without the helper.
    alone: std::cell::Cell<bool>,
}

impl UpdateThreads {
    /// `n` is 1 or 2.
    pub fn new(n: usize) -> std::io::Result<Self> {
        Ok(Self { helper: if n > 1 { Some(PairWorker::new()?) } else { None }, ..Self::default() })
    }

    /// Whether there are two threads.
    pub fn is_parallel(&self) -> bool {
        self.helper.is_some()
    }

    /// Starts one minibatch on `states` states, with the helper or, where the [`Pacer`] has
    /// measured that faster, without it: until the returned guard is dropped, every join runs both
    /// closures here. Dropping it records the minibatch's time.
    pub fn pace(&self, states: usize) -> Paced<'_> {
        let choice = self.helper.as_ref().map(|_| {
            let choice = self.pacer.get().choose();
            self.alone.set(!choice.with_helper);
            choice
        });
        Paced { threads: self, choice, states, start: Instant::now() }
    }

    /// Runs `a` and `b`, on two threads when there are two.
    pub fn join<A: FnOnce(), B: FnOnce() + Send>(&self, a: A, b: B) {
        self.join_resting(a, b, false)
    }

    /// [`UpdateThreads::join`], after which the second thread parks at once
    /// ([`PairWorker::join_then_rest`]).
    pub fn join_then_rest<A: FnOnce(), B: FnOnce() + Send>(&self, a: A, b: B) {
        self.join_resting(a, b, true)
    }

    fn join_resting<A: FnOnce(), B: FnOnce() + Send>(&self, a: A, b: B, rest_after: bool) {
        match &self.helper {
            Some(h) if !self.alone.get() => h.join_resting(a, b, rest_after),
            _ => {
                a();
                b();
            }
        }
    }
}

/// One minibatch started by [`UpdateThreads::pace`].
pub struct Paced<'a> {
    threads: &'a UpdateThreads,
    /// `None` without a helper: nothing to choose or record.
    choice: Option<PaceChoice>,
    states: usize,
    start: Instant,
}

impl Drop for Paced<'_> {
    fn drop(&mut self) {
        let Some(choice) = self.choice else { return };
        self.threads.alone.set(false);
        // A minibatch cut short by a panic says nothing about its choice's speed.
        if !std::thread::panicking() {
            let mut pacer = self.threads.pacer.get();
            pacer.record(choice, self.start.elapsed().as_secs_f64() / self.states.max(1) as f64);
            self.threads.pacer.set(pacer);
        }
    }
}

/// Chooses, minibatch by minibatch, whether the update's helper takes part, from the measured
/// time per state of recent minibatches with it and without it.
///
/// Why: on cores that another job shares, the two update threads meet several times per
/// minibatch, and whenever the kernel has preempted one of them the other waits for that
/// thread's next time slice, with its own core idle. With one busy process on two cores the
/// update took about twice its quiet time on two threads and less on one (BENCHMARKS.md,
/// "The update's helper, chosen by measurement"), because one thread against one busy process
/// keeps a core of its own. On a quiet host two threads are nearly twice as fast, and the pacer
/// stays with them, trying one thread alone at most once in [`Pacer::TRY_EVERY_MIN`] minibatches,
/// fewer the more it loses.
#[derive(Clone, Copy, Debug)]
pub struct Pacer {
    /// Seconds per state, smoothed: `[alone, with the helper]`.
    per_state: [Option<f64>; 2],
    with_helper: bool,
    since_try: u32,
    try_every: u32,
}

/// What [`Pacer::choose`] chose for one minibatch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PaceChoice {
    pub with_helper: bool,
    /// Whether this minibatch tries the choice the pacer does not hold the faster.
    pub trying: bool,
}

impl Pacer {
    /// The fewest minibatches between two tries of the other choice (and before the first one).
    pub const TRY_EVERY_MIN: u32 = 32;
    /// The most: a quiet host tries one thread alone about once in this many minibatches.
    pub const TRY_EVERY_MAX: u32 = 1024;
    /// A try that loses by more than this factor doubles the time to the next one.
    const CLEAR_LOSS: f64 = 1.25;
    /// Weight of a new measurement in the held choice's smoothed time.
    const SMOOTHING: f64 = 0.25;

    pub const fn new() -> Self {
        Self { per_state: [None, None], with_helper: true, since_try: 0, try_every: Self::TRY_EVERY_MIN }
    }

    /// The choice for the next minibatch.
    pub fn choose(&mut self) -> PaceChoice {
        if self.since_try >= self.try_every {
            return PaceChoice { with_helper: !self.with_helper, trying: true };
        }
        PaceChoice { with_helper: self.with_helper, trying: false }
    }

    /// Records a minibatch run as `choice` took `per_state` seconds per state.
    pub fn record(&mut self, choice: PaceChoice, per_state: f64) {
        if !per_state.is_finite() {
            return;
        }
        let slot = &mut self.per_state[usize::from(choice.with_helper)];
        *slot = Some(match *slot {
            // A try replaces what is known of its choice, which is as old as the last try.
            Some(old) if !choice.trying => old + Self::SMOOTHING * (per_state - old),
            _ => per_state,
        });
        let [alone, with_helper] = self.per_state;
        if choice.trying {
            self.since_try = 0;
            let held = self.per_state[usize::from(self.with_helper)];
            let lost_clearly = held.is_some_and(|held| per_state > Self::CLEAR_LOSS * held);
            self.try_every =
                if lost_clearly { (2 * self.try_every).min(Self::TRY_EVERY_MAX) } else { Self::TRY_EVERY_MIN };
        } else {
            self.since_try += 1;
        }
        if let (Some(alone), Some(with_helper)) = (alone, with_helper) {
            self.with_helper = with_helper <= alone;
        }
    }
}

impl Default for Pacer {
    fn default() -> Self {
        Self::new()
    }
}

/// The join protocol under loom: every interleaving of the caller and the helper (with a bound on
/// preemptions, `LOOM_MAX_PREEMPTIONS`, 4 unless set), with loom's atomics, mutexes, park and
/// unpark. Each model ends by dropping the worker, so exit on drop is checked in every one.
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
                let expected = info
                    .payload()
                    .downcast_ref::<&str>()
                    .is_some_and(|m| m.starts_with("expected:") || m.contains("from inside a join"));
                if !expected {
                    default(info)
                }
            }));
        });
    }

    /// Two joins whose `a` is empty: the helper takes `b`, or the caller calls it off and runs it,
    /// in every order; either way each `b` runs once and its write is seen after the join.
    #[test]
    fn loom_each_b_runs_once_taken_or_called_off() {
        check(|| {
            let w = PairWorker::new().unwrap();
            for i in 0..2u64 {
                let (mut x, mut y) = (0, 0);
                w.join(|| x = i + 1, || y += i + 10);
                assert_eq!((x, y), (i + 1, i + 10));
            }
        });
    }

    #[test]
    fn loom_a_join_then_rest_and_a_join() {
        check(|| {
            let w = PairWorker::new().unwrap();
            let mut y = 0;
            w.join_then_rest(|| (), || y += 1);
            w.join(|| (), || y += 1);
            assert_eq!(y, 2);
        });
    }

    #[test]
    fn loom_a_panic_in_b_is_reraised_with_its_payload() {
        quiet_expected_panics();
        check(|| {
            let w = PairWorker::new().unwrap();
            let r = catch_unwind(AssertUnwindSafe(|| w.join(|| (), || panic!("expected: b"))));
            assert_eq!(r.unwrap_err().downcast_ref::<&str>(), Some(&"expected: b"));
            let mut y = 0;
            w.join(|| (), || y = 1);
            assert_eq!(y, 1, "the worker takes jobs after a panic");
        });
    }

    #[test]
    fn loom_a_join_inside_a_join_is_refused() {
        quiet_expected_panics();
        check(|| {
            let w = PairWorker::new().unwrap();
            let mut y = 0;
            let r = catch_unwind(AssertUnwindSafe(|| w.join(|| w.join(|| (), || ()), || y = 1)));
            assert!(r.is_err());
            assert_eq!(y, 1, "the outer b ran once");
            let mut z = 0;
            w.join(|| (), || z = 1);
            assert_eq!(z, 1);
        });
    }
}
