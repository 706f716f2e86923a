//! The frame counter of long runs (`eval`, `export-gt`), drawn on stderr.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A frame counter drawn on stderr (`\rkitti-eval: k/n frames`), only when stderr is a terminal
/// and the run is long enough to need it. Safe to tick from several threads.
pub struct Progress {
    done: AtomicUsize,
    total: usize,
    draw: bool,
}

impl Progress {
    /// A counter for `total` frames; drawn only if `enabled`, stderr is a TTY and `total >= 50`.
    pub fn new(total: usize, enabled: bool) -> Progress {
        Progress { done: AtomicUsize::new(0), total, draw: enabled && total >= 50 && std::io::stderr().is_terminal() }
    }

    /// Counts one finished frame.
    pub fn tick(&self) {
        if !self.draw {
            return;
        }
        let k = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if k % 25 == 0 || k == self.total {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\rkitti-eval: {k}/{} frames", self.total);
            if k == self.total {
                let _ = writeln!(err);
            }
        }
    }
}
