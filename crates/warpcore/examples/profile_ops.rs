//! Runs one op serially, 5 times (or the count given as second argument), on an 8×3×128×416 batch, for profiling:
//! `cargo build --release -p warpcore --example profile_ops` then
//! `perf stat -e task-clock target/release/examples/profile_ops ssim|photometric|project|inverse|splat|none`
//! (`none` = input setup only). The benchmark of record is `bench/bench_warpcore.py`.
use std::time::Instant;
use warpcore::{forward_warp, inverse_warp, photometric_error, pose_vec_to_mat, project, ssim, Exec, TauForm, View};

fn main() {
    let (b, c, h, w) = (8usize, 3usize, 128usize, 416usize);
    let mut s = 1u64;
    let mut rnd = |lo: f32, hi: f32| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        lo + (hi - lo) * ((s >> 40) as f32 / (1u64 << 24) as f32)
    };
    let img: Vec<f32> = (0..b * c * h * w).map(|_| rnd(0.0, 1.0)).collect();
    let img2: Vec<f32> = (0..b * c * h * w).map(|_| rnd(0.0, 1.0)).collect();
    let depth: Vec<f32> = (0..b * h * w).map(|_| rnd(2.0, 30.0)).collect();
    let k = [241.67f32, 0.0, 204.17, 0.0, 246.28, 59.0, 0.0, 0.0, 1.0];
    let vecs: Vec<f32> = (0..b).flat_map(|_| [0.1f32, 0.02, 0.3, 0.005, 0.005, 0.005]).collect();
    let t = pose_vec_to_mat(View { data: &vecs, shape: &[b, 6] }).unwrap().data;
    let which = std::env::args().nth(1).unwrap_or_default();
    let (si, sd, st, sk) = ([b, c, h, w], [b, h, w], [b, 4, 4], [3, 3]);
    let repeats: usize = std::env::args().nth(2).and_then(|r| r.parse().ok()).unwrap_or(5);
    for _ in 0..repeats {
        let t0 = Instant::now();
        match which.as_str() {
            "ssim" => {
                drop(ssim(View { data: &img, shape: &si }, View { data: &img2, shape: &si }, Exec::Serial).unwrap())
            }
            "photometric" => drop(
                photometric_error(
                    View { data: &img, shape: &si },
                    View { data: &img2, shape: &si },
                    0.85,
                    Exec::Serial,
                )
                .unwrap(),
            ),
            "project" => drop(
                project(
                    View { data: &depth, shape: &sd },
                    View { data: &t, shape: &st },
                    View { data: &k, shape: &sk },
                    None,
                    TauForm::Multiplicative,
                    Exec::Serial,
                )
                .unwrap(),
            ),
            "none" => {}
            "inverse" => drop(
                inverse_warp(
                    View { data: &img, shape: &si },
                    View { data: &depth, shape: &sd },
                    View { data: &t, shape: &st },
                    View { data: &k, shape: &sk },
                    None,
                    TauForm::Multiplicative,
                    Exec::Serial,
                )
                .unwrap(),
            ),
            _ => drop(
                forward_warp(
                    View { data: &img, shape: &si },
                    View { data: &depth, shape: &sd },
                    View { data: &t, shape: &st },
                    View { data: &k, shape: &sk },
                    None,
                    TauForm::Multiplicative,
                    None,
                    Exec::Serial,
                )
                .unwrap(),
            ),
        }
        println!("{which}: {:.2} ms (serial)", t0.elapsed().as_secs_f64() * 1e3);
    }
}
