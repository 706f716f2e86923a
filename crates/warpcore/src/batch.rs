//! Running a per-sample kernel over the leading batch dimensions.
//!
//! Each sample is one task and is computed serially inside it, so the output never depends on
//! how rayon splits the batch: results are bit-identical for any thread count.

use rayon::prelude::*;

use crate::error::Result;

/// How a batched call is executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Exec {
    /// One sample after the other on the calling thread (no rayon). Used in forked processes,
    /// where rayon's global pool must not be touched.
    Serial,
    /// Samples in parallel on the current rayon pool (the global one, or the pool of an
    /// enclosing `ThreadPool::install`).
    #[default]
    Parallel,
}

/// Runs `f(b, out_b)` for every sample `b`, `out` split into chunks of `len`.
pub(crate) fn each1<A, F>(exec: Exec, n: usize, out: &mut [A], len: usize, f: F) -> Result<()>
where
    A: Send,
    F: Fn(usize, &mut [A]) -> Result<()> + Sync,
{
    each1_with(exec, n, out, len, || (), |_, b, o| f(b, o))
}

/// [`each1`] with per-task scratch: `f(scratch, b, out_b)`, `scratch` made by `init` once per
/// rayon work split (once in total when serial) and reused for the samples of that split.
/// `f` must leave the scratch as it needs to find it (or overwrite what it reads), so results
/// do not depend on the split.
pub(crate) fn each1_with<A, S, I, F>(exec: Exec, n: usize, out: &mut [A], len: usize, init: I, f: F) -> Result<()>
where
    A: Send,
    I: Fn() -> S + Sync + Send,
    F: Fn(&mut S, usize, &mut [A]) -> Result<()> + Sync,
{
    if n == 0 || len == 0 {
        return Ok(());
    }
    match exec {
        Exec::Serial => {
            let mut scratch = init();
            out.chunks_mut(len).enumerate().try_for_each(|(b, o)| f(&mut scratch, b, o))
        }
        Exec::Parallel => out.par_chunks_mut(len).enumerate().try_for_each_init(init, |s, (b, o)| f(s, b, o)),
    }
}

/// Runs `f(scratch, b, a_b, c_b)` for every sample `b`, with two outputs, and per-task scratch as
/// [`each1_with`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn each2_with<A, C, S, I, F>(
    exec: Exec,
    n: usize,
    a: &mut [A],
    len_a: usize,
    c: &mut [C],
    len_c: usize,
    init: I,
    f: F,
) -> Result<()>
where
    A: Send,
    C: Send,
    I: Fn() -> S + Sync + Send,
    F: Fn(&mut S, usize, &mut [A], &mut [C]) -> Result<()> + Sync,
{
    if n == 0 || len_a == 0 || len_c == 0 {
        return Ok(());
    }
    match exec {
        Exec::Serial => {
            let mut scratch = init();
            a.chunks_mut(len_a)
                .zip(c.chunks_mut(len_c))
                .enumerate()
                .try_for_each(|(b, (x, y))| f(&mut scratch, b, x, y))
        }
        Exec::Parallel => a
            .par_chunks_mut(len_a)
            .zip(c.par_chunks_mut(len_c))
            .enumerate()
            .try_for_each_init(init, |s, (b, (x, y))| f(s, b, x, y)),
    }
}
