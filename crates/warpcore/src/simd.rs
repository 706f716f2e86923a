//! Runtime choice of the instruction set for the hot loops (SSIM, photometric error).
//!
//! The crate is built for the baseline x86-64 target (SSE2: two `f64` lanes). [`with_avx2!`]
//! compiles a kernel a second time with AVX2 enabled (four `f64` lanes) and picks that copy when
//! the running CPU has it. Only the vector width changes: Rust never contracts `a * b + c` into
//! an FMA, so both copies perform the same IEEE operations in the same order and give
//! bit-identical results (checked by the tests in `ssim.rs`).

/// `with_avx2!(pub(crate) fn name => body_fn(arg: Type, …));` defines `name(arg, …)` that runs
/// `body_fn(arg, …)` — an `#[inline(always)]` function returning `()` — through an AVX2-enabled
/// copy when the CPU supports AVX2, else the baseline copy. `body_fn` must not call closures in
/// its hot loops: a closure is compiled without the caller's target features.
macro_rules! with_avx2 {
    ($(#[$meta:meta])* $vis:vis fn $name:ident => $body:ident($($arg:ident: $ty:ty),* $(,)?);) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the running CPU supports AVX2 (checked just above).
                    unsafe { avx2($($arg),*) };
                    return;
                }
            }
            $body($($arg),*)
        }
    };
}

pub(crate) use with_avx2;
