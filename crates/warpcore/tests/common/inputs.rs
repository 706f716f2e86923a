//! Small deterministic inputs, shared by the integration tests (`tests/common/mod.rs`) and the
//! crate's unit tests (`src/testing.rs` includes this file).

/// Deterministic pseudo-random values in `[lo, hi)` (xorshift; no extra dependency).
pub fn noise(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            lo + (hi - lo) * ((s >> 40) as f32 / (1u64 << 24) as f32)
        })
        .collect()
}

/// A pinhole `K` for a `w × h` image (focal 0.8·w, principal point at the centre).
pub fn k_for(w: usize, h: usize) -> [f32; 9] {
    let f = 0.8 * w as f32;
    [f, 0.0, (w as f32 - 1.0) / 2.0, 0.0, f, (h as f32 - 1.0) / 2.0, 0.0, 0.0, 1.0]
}
