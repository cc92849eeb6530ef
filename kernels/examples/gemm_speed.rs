//! Throughput of the GEMM (gemm crate) on convolution shapes, one thread: whole matrix in one
//! call against row tiles of it (as `Conv::run` calls it). Run with
//! `cargo run --release -p grasp_kernels --example gemm_speed`; in a profile with debug assertions
//! on in gemm, the figures drop about four-fold.
use std::time::Instant;

fn time(m: usize, n: usize, k: usize, tile: usize) -> f64 {
    let a = vec![1.0f32; m * k];
    let b = vec![1.0f32; k * n];
    let mut c = vec![0.0f32; m * n];
    let run = |c: &mut [f32]| {
        for r0 in (0..m).step_by(tile) {
            let rows = tile.min(m - r0);
            // SAFETY: row-major a (m x k), b (k x n), c (m x n).
            unsafe {
                gemm::gemm(
                    rows,
                    n,
                    k,
                    c.as_mut_ptr().add(r0 * n),
                    1,
                    n as isize,
                    true,
                    a.as_ptr().add(r0 * k),
                    1,
                    k as isize,
                    b.as_ptr(),
                    1,
                    n as isize,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                )
            }
        }
    };
    run(&mut c);
    let reps = 10;
    let t = Instant::now();
    for _ in 0..reps {
        run(&mut c);
    }
    let dt = t.elapsed().as_secs_f64() / reps as f64;
    (m * n * k) as f64 / dt / 1e9
}

fn main() {
    for (m, n, k) in [
        (1024, 1024, 1024),
        (3136, 64, 576),
        (3136, 64, 2592),
        (784, 128, 1152),
        (196, 256, 2304),
        (12544, 16, 147),
        (12544, 24, 343),
        (3136, 16, 144),
        (3136, 2, 64),
        (3136, 256, 64),
    ] {
        let tiles: Vec<String> = [m, 1024, 256, 64]
            .iter()
            .map(|&t| format!("{t}: {:5.1}", time(m, n, k, t)))
            .collect();
        println!(
            "m {m:5} n {n:5} k {k:5}  GMAC/s by tile rows  {}",
            tiles.join("  ")
        );
    }
}
