//! The synchronisation the update threads are built from: `std`'s, or under `--cfg loom` the model checker's
//! own types, so that `cargo xtask test`'s loom run explores every interleaving of the crew's
//! protocol (post, take, call-off, park and unpark, panics, exit) with the same source.

#[cfg(loom)]
pub(crate) use loom::sync::atomic::{AtomicBool, AtomicU8, Ordering};
#[cfg(loom)]
pub(crate) use loom::sync::{Arc, Mutex};
#[cfg(loom)]
pub(crate) use loom::thread;

#[cfg(not(loom))]
pub(crate) use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
#[cfg(not(loom))]
pub(crate) use std::sync::{Arc, Mutex};
#[cfg(not(loom))]
pub(crate) use std::thread;

use std::time::{Duration, Instant};

/// Whether a waiter that started at `start` still spins rather than parks. Never under loom: a
/// spin's outcome depends on the clock, which a model checker cannot replay, and parking at once
/// is one of the interleavings spinning allows anyway.
pub(crate) fn still_spinning(start: Instant, limit: Duration) -> bool {
    !cfg!(loom) && start.elapsed() < limit
}
