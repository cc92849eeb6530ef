//! EXPERIMENT (not committed): bottleneck blocks at 14x14, each layer kind's fastest time inside a
//! chain of distinct blocks against the same layer repeated on one input, interleaved in one
//! process.
use grasp_kernels::{Conv, Maps};
use std::time::Instant;

fn values(n: usize, seed: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (((i * 7919 + seed * 104729) % 2003) as f32 / 1001.5 - 1.0) * 0.05)
        .collect()
}

fn main() {
    grasp_kernels::retain_freed_memory();
    let threads = std::env::var("THREADS").map_or(2, |t| t.parse().unwrap());
    let blocks: usize = std::env::var("BLOCKS").map_or(20, |t| t.parse().unwrap());
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .unwrap();
    let side = 14;
    let mk = |cin: usize, n: usize, k: usize, seed: usize| {
        Conv::from_oihw(
            &values(n * cin * k * k, seed),
            vec![0.01; n],
            [n, cin, k],
            1,
            k / 2,
            1,
        )
    };
    let convs: Vec<[Conv; 3]> = (0..blocks)
        .map(|b| {
            [
                mk(1024, 256, 1, 3 * b),
                mk(256, 256, 3, 3 * b + 1),
                mk(256, 1024, 1, 3 * b + 2),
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
    let a0 = convs[0][0].forward(&[x0.view()], true);
    let h0 = convs[0][1].forward(&[a0.view()], true);
    let mut chain = [f64::MAX; 3];
    let mut alone = [f64::MAX; 3];
    let started = Instant::now();
    let time = |f: &dyn Fn() -> Maps| {
        let t = Instant::now();
        let m = f();
        (t.elapsed().as_secs_f64(), m)
    };
    while started.elapsed().as_secs_f64() < 6.0 {
        rayon::scope(|_| {
            let mut x = x0.clone();
            for c in &convs {
                let (t, a) = time(&|| c[0].forward(&[x.view()], true));
                chain[0] = chain[0].min(t);
                let (t, h) = time(&|| c[1].forward(&[a.view()], true));
                chain[1] = chain[1].min(t);
                let (t, y) = time(&|| c[2].forward_with(&[h.view()], Some(x.view()), true));
                chain[2] = chain[2].min(t);
                x = y;
            }
            for _ in 0..3 {
                let c = &convs[0];
                let (t, _) = time(&|| c[0].forward(&[x0.view()], true));
                alone[0] = alone[0].min(t);
                let (t, _) = time(&|| c[1].forward(&[a0.view()], true));
                alone[1] = alone[1].min(t);
                let (t, _) = time(&|| c[2].forward_with(&[h0.view()], Some(x0.view()), true));
                alone[2] = alone[2].min(t);
            }
        });
    }
    println!("{threads} threads: chain {:.3} {:.3} {:.3} ms, alone {:.3} {:.3} {:.3} ms, ratio {:.2} {:.2} {:.2}",
        chain[0]*1e3, chain[1]*1e3, chain[2]*1e3, alone[0]*1e3, alone[1]*1e3, alone[2]*1e3,
        chain[0]/alone[0], chain[1]/alone[1], chain[2]/alone[2]);
}
