//! How long work reports its progress without knowing who watches: library
//! code takes a `&dyn Progress`, the CLI implements it with indicatif, tests
//! and pipelines inside tests pass [`NoProgress`].

use std::sync::atomic::{AtomicBool, Ordering};

/// One unit of long work (a file read, a pass over a dataset).
pub trait Task: Send + Sync {
    fn inc(&self, n: u64);
    fn set_message(&self, msg: String);
    fn finish(&self);
}

/// A source of progress reports.
pub trait Progress: Send + Sync {
    /// Starts a task; `total` is in the task's own units when known.
    fn task(&self, label: &str, total: Option<u64>) -> Box<dyn Task>;
}

/// Reports nothing.
pub struct NoProgress;

struct NoTask;

impl Task for NoTask {
    fn inc(&self, _: u64) {}
    fn set_message(&self, _: String) {}
    fn finish(&self) {}
}

impl Progress for NoProgress {
    fn task(&self, _: &str, _: Option<u64>) -> Box<dyn Task> {
        Box::new(NoTask)
    }
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Marks the process as interrupted (the CLI's Ctrl-C handler calls this);
/// long loops poll [`interrupted`] and stop cleanly, so temporary outputs are
/// removed by their destructors rather than left behind by an abrupt exit.
pub fn interrupt() {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::Relaxed)
}
