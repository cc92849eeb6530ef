//! Throughput of one convolution shape (its fastest run), one thread by default:
//! `cargo run --release -p grasp_kernels --example conv_speed -- SIDE IN OUT KERNEL STRIDE PAD DIL`
//! (no arguments: a few of the shipped networks' hot shapes). `GRASP_NO_AVX512=1` times the
//! fallback (im2col + the gemm crate) instead of the micro-kernels; `PLANAR=1` times the layer as
//! a network's first, from a planar input (pixel-lane kernels where they fit); `COLD=n` runs n
//! copies of the layer in turn, so that its weights come from memory, as in a large network.
use grasp_kernels::{Conv, Maps, PlanarInput};
use std::time::Instant;

fn time(side: usize, cin: usize, n: usize, k: usize, s: usize, p: usize, d: usize) {
    // `VIEWS=96,64,...`: the input as separate maps of these channels (a concatenation read in
    // place); else one.
    let split: Vec<usize> = std::env::var("VIEWS").map_or(vec![cin], |v| {
        v.split(',').map(|c| c.parse().expect("VIEWS")).collect()
    });
    assert_eq!(split.iter().sum::<usize>(), cin, "VIEWS must add up to IN");
    let maps: Vec<Maps> = split
        .iter()
        .map(|&c| Maps {
            batch: 1,
            height: side,
            width: side,
            channels: c,
            data: (0..side * side * c).map(|i| (i % 7) as f32 * 0.1).collect(),
        })
        .collect();
    let views: Vec<_> = maps.iter().map(Maps::view).collect();
    let w: Vec<f32> = (0..n * cin * k * k)
        .map(|i| (i % 5) as f32 * 0.01)
        .collect();
    let conv = Conv::from_oihw(&w, vec![0.0; n], [n, cin, k], s, p, d);
    let planar: Vec<f32> = (0..side * side * cin)
        .map(|i| (i % 7) as f32 * 0.1)
        .collect();
    let planes: Vec<usize> = (0..cin).collect();
    let input = PlanarInput {
        data: &planar,
        batch: 1,
        side,
        planes: &planes,
    };
    // `COLD=n`: n copies of the layer (weights a little apart) run in turn.
    let cold: usize = std::env::var("COLD").map_or(0, |v| v.parse().expect("COLD"));
    let copies: Vec<Conv> = (0..cold)
        .map(|c| {
            Conv::from_oihw(
                &w.iter().map(|x| x + c as f32 * 1e-3).collect::<Vec<_>>(),
                vec![0.0; n],
                [n, cin, k],
                s,
                p,
                d,
            )
        })
        .collect();
    for c in &copies {
        std::hint::black_box(c.forward(&views, true));
    }
    let turn = std::cell::Cell::new(0usize);
    let forward = || {
        if cold > 0 {
            let i = turn.get();
            turn.set(i + 1);
            return copies[i % cold].forward(&views, true);
        }
        if std::env::var_os("PLANAR").is_some() {
            conv.forward_planar(input, true)
        } else {
            conv.forward(&views, true)
        }
    };
    let out = forward();
    // The fastest run in a second of runs: the least disturbed by whatever else shares the cores
    // (the median too, for how it runs under that load).
    let started = Instant::now();
    let mut runs = Vec::new();
    while started.elapsed().as_secs_f64() < 1.0 {
        let t = Instant::now();
        std::hint::black_box(forward());
        runs.push(t.elapsed().as_secs_f64());
    }
    runs.sort_by(f64::total_cmp);
    let (dt, median) = (runs[0], runs[runs.len() / 2]);
    let macs = (out.data.len() * cin * k * k) as f64;
    println!(
        "{side}x{side}x{cin} -> {}x{}x{n}, {k}x{k}/{s} pad {p} dil {d}: {:.3} ms, {:.1} GMAC/s (median {:.3} ms)",
        out.height,
        out.width,
        dt * 1e3,
        macs / dt / 1e9,
        median * 1e3
    );
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("numbers"))
        .collect();
    grasp_kernels::retain_freed_memory();
    let threads = std::env::var("THREADS").map_or(1, |t| t.parse().expect("THREADS"));
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .expect("thread pool");
    if let [side, cin, n, k, s, p, d] = args[..] {
        time(side, cin, n, k, s, p, d);
        return;
    }
    for &(side, cin, n, k, s, p, d) in &[
        (224, 3, 16, 7, 2, 3, 1),
        (224, 7, 24, 7, 2, 3, 1),
        (56, 16, 16, 3, 1, 1, 1),
        (28, 32, 32, 3, 1, 1, 1),
        (7, 128, 128, 3, 1, 1, 1),
        (4, 2048, 2048, 3, 1, 1, 1),
        (14, 704, 256, 3, 1, 8, 8),
        (56, 288, 64, 3, 1, 8, 8),
    ] {
        time(side, cin, n, k, s, p, d);
    }
}
