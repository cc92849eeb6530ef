//! ResNet-152's 14 x 14 bottleneck layers (1x1 1024 -> 256, 3x3 256 -> 256, 1x1 256 -> 1024 plus
//! the residual): each one's fastest time inside a chain of `BLOCKS` blocks with distinct weights
//! (every layer reads what the one before just wrote, as in the network) against the same layer
//! repeated on one input, the two interleaved in one process so that the machine's changes of
//! speed hit both alike:
//! `THREADS=2 BLOCKS=20 cargo run --release -p grasp_kernels --example chain_speed`.
use grasp_kernels::{Conv, Maps};
use std::time::Instant;

/// Deterministic small weights and inputs.
fn values(n: usize, seed: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.5 - 1.0) * 0.05)
        .collect()
}

fn env(name: &str, default: usize) -> usize {
    std::env::var(name).map_or(default, |v| v.parse().expect("a number"))
}

fn main() {
    grasp_kernels::retain_freed_memory();
    let threads = env("THREADS", 2);
    let blocks = env("BLOCKS", 20);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .expect("thread pool");
    let side = 14;
    let conv = |cin: usize, n: usize, k: usize, seed: usize| {
        let w = values(n * cin * k * k, seed);
        Conv::from_oihw(&w, vec![0.01; n], [n, cin, k], 1, k / 2, 1)
    };
    let chain: Vec<[Conv; 3]> = (0..blocks)
        .map(|b| {
            [
                conv(1024, 256, 1, 3 * b),
                conv(256, 256, 3, 3 * b + 1),
                conv(256, 1024, 1, 3 * b + 2),
            ]
        })
        .collect();
    let x0 = Maps {
        batch: 1,
        height: side,
        width: side,
        channels: 1024,
        data: values(side * side * 1024, 99),
    };
    let a0 = chain[0][0].forward(&[x0.view()], true);
    let h0 = chain[0][1].forward(&[a0.view()], true);
    let time = |f: &dyn Fn() -> Maps| {
        let t = Instant::now();
        let m = f();
        (t.elapsed().as_secs_f64(), m)
    };
    let (mut in_chain, mut alone) = ([f64::MAX; 3], [f64::MAX; 3]);
    let started = Instant::now();
    while started.elapsed().as_secs_f64() < 6.0 {
        // On the pool, as the network runs.
        rayon::scope(|_| {
            let mut x = x0.clone();
            for [reduce, spatial, expand] in &chain {
                let (t, a) = time(&|| reduce.forward(&[x.view()], true));
                in_chain[0] = in_chain[0].min(t);
                let (t, h) = time(&|| spatial.forward(&[a.view()], true));
                in_chain[1] = in_chain[1].min(t);
                let (t, y) = time(&|| expand.forward_with(&[h.view()], Some(x.view()), true));
                in_chain[2] = in_chain[2].min(t);
                x = y;
            }
            let [reduce, spatial, expand] = &chain[0];
            for _ in 0..3 {
                let (t, _) = time(&|| reduce.forward(&[x0.view()], true));
                alone[0] = alone[0].min(t);
                let (t, _) = time(&|| spatial.forward(&[a0.view()], true));
                alone[1] = alone[1].min(t);
                let (t, _) = time(&|| expand.forward_with(&[h0.view()], Some(x0.view()), true));
                alone[2] = alone[2].min(t);
            }
        });
    }
    let names = ["1x1 1024->256", "3x3 256->256", "1x1 256->1024 + residual"];
    println!("{threads} threads, {blocks} blocks, fastest runs:");
    for i in 0..3 {
        println!(
            "  {:<25} in the chain {:.3} ms, alone {:.3} ms ({:.2}x)",
            names[i],
            in_chain[i] * 1e3,
            alone[i] * 1e3,
            in_chain[i] / alone[i]
        );
    }
}
