//! `kitti-eval` binary: see `kitti_eval::cli`.

fn main() -> std::process::ExitCode {
    let code = kitti_eval::cli::run(std::env::args_os());
    std::process::ExitCode::from(code.clamp(0, 255) as u8)
}
