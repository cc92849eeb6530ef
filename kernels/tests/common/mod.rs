//! Convolutions against a direct loop over the definition, on shapes that take every path:
//! inputs read in place (rows cut where taps leave the image, border pixels in column tiles),
//! one block per kernel row or per tap (dilation, channel slices), wide (strided tiles) and
//! narrow (gathered tiles) outputs, partial panels, residuals, batches.
//! Shared by `conv.rs` (the kernels this CPU picks) and `fallback.rs` (im2col + gemm).
use grasp_kernels::{Conv, Maps, PlanarInput, Target, View};

/// Deterministic values in [-1, 1).
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn maps(batch: usize, side: usize, channels: usize, seed: u64) -> Maps {
    Maps {
        batch,
        height: side,
        width: side + 1,
        channels,
        data: values(batch * side * (side + 1) * channels, seed),
    }
}

/// The convolution by its definition, OIHW weights, inputs' channels concatenated.
#[allow(clippy::too_many_arguments)]
fn reference(
    inputs: &[View],
    weight: &[f32],
    bias: &[f32],
    [n, cin, k]: [usize; 3],
    (s, p, d): (usize, usize, usize),
    residual: Option<&Maps>,
    relu: bool,
) -> Maps {
    let x = inputs[0].maps;
    let oh = (x.height + 2 * p - d * (k - 1) - 1) / s + 1;
    let ow = (x.width + 2 * p - d * (k - 1) - 1) / s + 1;
    let mut out = Maps::zeros(x.batch, oh, ow, n);
    for b in 0..x.batch {
        for oy in 0..oh {
            for ox in 0..ow {
                for co in 0..n {
                    let mut acc = bias[co] as f64;
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (oy * s + ky * d) as isize - p as isize;
                            let ix = (ox * s + kx * d) as isize - p as isize;
                            if iy < 0 || ix < 0 || iy >= x.height as isize || ix >= x.width as isize
                            {
                                continue;
                            }
                            let pixel = (b * x.height + iy as usize) * x.width + ix as usize;
                            let mut ci = 0;
                            for v in inputs {
                                for c in 0..v.channels {
                                    let xv = v.maps.data[pixel * v.maps.channels + v.offset + c];
                                    let w = weight[((co * cin + ci) * k + ky) * k + kx];
                                    acc += (xv * w) as f64;
                                    ci += 1;
                                }
                            }
                        }
                    }
                    let at = ((b * oh + oy) * ow + ox) * n + co;
                    if let Some(r) = residual {
                        acc += r.data[at] as f64;
                    }
                    out.data[at] = if relu {
                        acc.max(0.0) as f32
                    } else {
                        acc as f32
                    };
                }
            }
        }
    }
    out
}

/// The largest absolute difference between two maps' values.
fn worst_difference(got: &Maps, want: &Maps) -> f32 {
    got.data
        .iter()
        .zip(&want.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
}

struct Case {
    batch: usize,
    side: usize,
    /// Channels of each input's maps and the slice of them the view takes.
    views: Vec<(usize, usize, usize)>,
    out: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
    residual: bool,
    relu: bool,
    /// Whether the layer must run as Winograd F(2x2, 3x3) where the micro-kernels run.
    winograd: bool,
}

fn check(case: &Case, seed: u64) {
    let sources: Vec<Maps> = case
        .views
        .iter()
        .enumerate()
        .map(|(i, &(c, _, _))| maps(case.batch, case.side, c, seed + i as u64))
        .collect();
    let views: Vec<View> = sources
        .iter()
        .zip(&case.views)
        .map(|(m, &(_, offset, channels))| View {
            maps: m,
            offset,
            channels,
        })
        .collect();
    let cin: usize = views.iter().map(|v| v.channels).sum();
    let (n, k) = (case.out, case.kernel);
    let weight = values(n * cin * k * k, seed + 100);
    let bias = values(n, seed + 200);
    let conv = Conv::from_oihw(
        &weight,
        bias.clone(),
        [n, cin, k],
        case.stride,
        case.padding,
        case.dilation,
    );
    if case.winograd {
        assert_eq!(
            conv.runs_as_winograd(&views),
            grasp_kernels::packed::available(),
            "Winograd where the micro-kernels run"
        );
    }
    let (oh, ow) = (conv.output_side(case.side), conv.output_side(case.side + 1));
    let residual = case.residual.then(|| Maps {
        batch: case.batch,
        height: oh,
        width: ow,
        channels: n,
        data: values(case.batch * oh * ow * n, seed + 300),
    });
    let expected = reference(
        &views,
        &weight,
        &bias,
        [n, cin, k],
        (case.stride, case.padding, case.dilation),
        residual.as_ref(),
        case.relu,
    );
    let got = conv.forward_with(&views, residual.as_ref().map(|r| r.view()), case.relu);
    assert_eq!(
        (got.height, got.width, got.channels),
        (expected.height, expected.width, expected.channels)
    );
    let worst = worst_difference(&got, &expected);
    let tolerance = 1e-5 * (cin * k * k) as f32;
    assert!(
        worst <= tolerance,
        "worst difference {worst} (tolerance {tolerance}) for {} x {} x {} in, {n} out, {k}x{k}/{} pad {} dil {}",
        case.batch,
        case.side,
        cin,
        case.stride,
        case.padding,
        case.dilation
    );
    // Written into a slice of wider maps, the other channels untouched.
    let mut wide = Maps::zeros(case.batch, oh, ow, n + 5);
    wide.data.iter_mut().for_each(|v| *v = 7.0);
    conv.run(
        &views,
        Target {
            maps: &mut wide,
            offset: 3,
        },
        residual.as_ref().map(|r| r.view()),
        case.relu,
    );
    for (px, want) in wide.data.chunks(n + 5).zip(got.data.chunks(n)) {
        assert_eq!(&px[3..3 + n], want);
        assert!(px[..3].iter().chain(&px[3 + n..]).all(|&v| v == 7.0));
    }
}

fn case(side: usize, cin: usize, out: usize, kernel: usize, stride: usize, padding: usize) -> Case {
    Case {
        batch: 1,
        side,
        views: vec![(cin, 0, cin)],
        out,
        kernel,
        stride,
        padding,
        dilation: 1,
        residual: false,
        relu: true,
        winograd: false,
    }
}

pub fn wide_outputs_match_the_definition() {
    check(&case(30, 7, 24, 7, 2, 3), 1); // a stem, partial second panel
    check(&case(20, 5, 16, 3, 1, 1), 2);
    check(&case(17, 9, 40, 1, 1, 0), 3); // 1x1 read in place
    check(&case(26, 6, 3, 1, 2, 0), 4); // 1x1 stride 2, few outputs
    check(&case(14, 4, 33, 3, 1, 0), 5); // valid padding in place
    check(&case(12, 20, 90, 3, 1, 1), 25); // tiles of four panels and of the last two
    check(&case(40, 5, 20, 5, 2, 2), 26); // stride 2, rows cut at both borders (wider than 16)
}

pub fn narrow_outputs_match_the_definition() {
    check(&case(4, 40, 70, 3, 1, 1), 6); // a few pixels: gathered tiles
    check(&case(9, 12, 18, 3, 2, 1), 7);
    check(&case(7, 30, 16, 1, 1, 0), 8);
    check(&case(1, 8, 5, 3, 1, 1), 9);
    check(&case(3, 1024, 20, 1, 1, 0), 14); // patch rows 4 KB apart: moved a line apart
}

pub fn slices_dilation_residual_and_batches_match_the_definition() {
    let mut c = case(24, 0, 20, 3, 1, 2);
    c.views = vec![(10, 2, 5), (6, 0, 6)]; // two views, one a channel slice
    c.dilation = 2;
    c.residual = true;
    check(&c, 10);
    let mut c = case(16, 0, 12, 3, 1, 0);
    c.views = vec![(9, 4, 5)]; // one slice in place: a block per tap
    c.relu = false;
    check(&c, 11);
    let mut c = case(13, 6, 19, 3, 1, 1);
    c.batch = 3;
    c.residual = true;
    check(&c, 12);
    let mut c = case(5, 6, 35, 3, 1, 1);
    c.batch = 2;
    c.residual = true;
    check(&c, 13);
}

/// 3x3 stride-1 layers run as Winograd F(2x2, 3x3): whole-map steps (few blocks for their
/// channels) and chunks of blocks (many), odd output sides (a block half outside), channel
/// counts that end in part of a register, paddings 0 to 2, a channel slice read in place,
/// residuals, batches.
pub fn winograd_layers_match_the_definition() {
    let winograd = |side, cin, out, padding| Case {
        winograd: true,
        ..case(side, cin, out, 3, 1, padding)
    };
    check(&winograd(14, 128, 128, 1), 40); // steps: 56 blocks
    check(&winograd(13, 64, 64, 1), 48); // the fewest channels, chunks
    let mut c = winograd(11, 136, 100, 1); // steps, tails in and out
    c.residual = true;
    check(&c, 41);
    let mut c = winograd(20, 72, 136, 1); // chunks, tails in and out
    c.residual = true;
    check(&c, 42);
    let mut c = winograd(11, 64, 128, 1); // chunks over two images
    c.batch = 2;
    c.relu = false;
    check(&c, 43);
    check(&winograd(14, 96, 96, 0), 44);
    check(&winograd(10, 128, 64, 2), 45);
    let mut c = winograd(11, 0, 80, 1);
    c.views = vec![(140, 6, 128)]; // a slice of wider maps
    check(&c, 46);
    check(&winograd(11, 512, 64, 1), 47); // 36 blocks, near the fewest, a long reduction
}

/// Taps outside the input skipped per segment of a row and per row: dilations as large as the
/// map, reductions of several parts that cut a tap's channels, views read in place, outputs
/// none of whose taps is inside (the bias alone).
pub fn skipped_taps_match_the_definition() {
    let mut c = case(14, 0, 40, 3, 1, 8);
    c.views = vec![(150, 0, 150), (30, 0, 30), (20, 4, 12)]; // 3 x 3 x 192: parts cross taps
    c.dilation = 8;
    check(&c, 20);
    let mut c = case(11, 70, 16, 3, 1, 6);
    c.dilation = 6;
    c.residual = true;
    check(&c, 21);
    let mut c = case(9, 0, 33, 1, 1, 0);
    c.views = vec![(20, 0, 20), (8, 3, 5)]; // 1x1 over two views: one long row
    check(&c, 22);
    let mut c = case(7, 5, 18, 1, 1, 2); // a 1x1 with padding: a border of bias alone
    c.relu = false;
    check(&c, 23);
    check(&case(19, 100, 20, 3, 2, 1), 24); // stride 2, 900-row reduction
    check(&case(9, 300, 16, 3, 1, 1), 27); // 2700 rows: three parts of one panel
    let mut c = case(8, 260, 64, 3, 1, 1); // four panels, three parts, a residual
    c.residual = true;
    check(&c, 28);
}

/// Selected planes of a planar input interleaved into channels-last maps: 3 planes (16 pixels
/// a step where AVX-512 is present, and the tail), 1, 4, 7 and 2 (the generic loop), batches,
/// planes out of order, maps of more than one parallel block.
pub fn planar_interleave_matches_the_definition() {
    for (batch, side, total, planes) in [
        (1, 70, 7, vec![0, 1, 2]),
        (2, 9, 4, vec![3, 0, 2]),
        (1, 5, 7, vec![6]),
        (2, 13, 7, vec![1, 2, 4, 6]),
        (1, 11, 7, vec![0, 1, 2, 3, 4, 5, 6]),
        (1, 7, 3, vec![2, 0]),
    ] {
        let area = side * side;
        let input = values(batch * total * area, side as u64);
        let maps = Maps::from_planar(&input, batch, side, &planes);
        assert_eq!(
            (maps.batch, maps.height, maps.width, maps.channels),
            (batch, side, side, planes.len())
        );
        for b in 0..batch {
            for p in 0..area {
                for (c, &plane) in planes.iter().enumerate() {
                    assert_eq!(
                        maps.data[(b * area + p) * planes.len() + c],
                        input[(b * total + plane) * area + p],
                        "{side} px, planes {planes:?}: image {b} pixel {p} channel {c}"
                    );
                }
            }
        }
    }
}

/// A network's first layer from selected planes of a planar input (the pixel-lane kernels for
/// 8 to 32 outputs where AVX-512 is present, else interleaved first): both strides, output
/// rows that end in part of a 16-pixel register, tiles of one to three registers, batches,
/// planes picked out of order.
pub fn planar_inputs_match_the_definition() {
    struct Planar {
        batch: usize,
        side: usize,
        /// Planes of the input, and those the layer reads.
        total: usize,
        planes: &'static [usize],
        out: usize,
        /// Kernel, stride, padding.
        shape: [usize; 3],
        relu: bool,
    }
    let case = |batch, side, total, planes, out, shape, relu| Planar {
        batch,
        side,
        total,
        planes,
        out,
        shape,
        relu,
    };
    let cases = [
        case(1, 40, 7, &[0, 1, 2, 3, 4, 5, 6], 24, [7, 2, 3], true), // the grid network's stem
        case(2, 37, 7, &[6, 2, 0], 24, [7, 2, 3], false),
        case(1, 21, 4, &[3], 8, [5, 2, 2], true),
        case(2, 19, 3, &[1, 0], 8, [3, 1, 1], true),
        case(1, 35, 3, &[0, 1, 2], 16, [7, 2, 3], true), // the uni-modal network's stem
        case(1, 230, 3, &[2, 0, 1], 16, [7, 2, 3], true), // 115 wide: tiles of 3, 3 and 2 registers
        case(2, 70, 2, &[1, 0], 8, [3, 1, 1], false),    // 70 wide: 3 and 2 registers
        case(1, 60, 4, &[0, 1, 2, 3], 32, [7, 2, 3], true), // GraspNet's stem
        case(1, 33, 3, &[0, 1, 2], 48, [7, 2, 3], true), // three panels: interleaved first
        case(1, 3, 2, &[0, 1], 24, [7, 2, 3], true),     // smaller than the kernel
    ];
    for (seed, c) in cases.iter().enumerate() {
        let (batch, side, total, planes, n, relu) =
            (c.batch, c.side, c.total, c.planes, c.out, c.relu);
        let [k, s, p] = c.shape;
        let data = values(batch * total * side * side, seed as u64 + 40);
        let cin = planes.len();
        let mut interleaved = Maps::zeros(batch, side, side, cin);
        for b in 0..batch {
            for px in 0..side * side {
                for (c, &plane) in planes.iter().enumerate() {
                    interleaved.data[(b * side * side + px) * cin + c] =
                        data[(b * total + plane) * side * side + px];
                }
            }
        }
        let weight = values(n * cin * k * k, seed as u64 + 140);
        let bias = values(n, seed as u64 + 240);
        let conv = Conv::from_oihw(&weight, bias.clone(), [n, cin, k], s, p, 1);
        let expected = reference(
            &[interleaved.view()],
            &weight,
            &bias,
            [n, cin, k],
            (s, p, 1),
            None,
            relu,
        );
        let got = conv.forward_planar(
            PlanarInput {
                data: &data,
                batch,
                side,
                planes,
            },
            relu,
        );
        assert_eq!(
            (got.batch, got.height, got.width, got.channels),
            (batch, expected.height, expected.width, n)
        );
        let worst = worst_difference(&got, &expected);
        let tolerance = 1e-5 * (cin * k * k) as f32;
        assert!(
            worst <= tolerance,
            "planar case {seed}: worst difference {worst} (tolerance {tolerance})"
        );
    }
}

/// The transposed convolution by its definition: every input pixel scatters its kernel.
fn deconv_reference(
    x: &Maps,
    weight: &[f32],
    bias: &[f32],
    [ci_n, co_n, k]: [usize; 3],
    s: usize,
    p: usize,
) -> Maps {
    let side = |n: usize| (n - 1) * s + k - 2 * p;
    let (oh, ow) = (side(x.height), side(x.width));
    let mut out = Maps::zeros(x.batch, oh, ow, co_n);
    for px in out.data.chunks_mut(co_n) {
        px.copy_from_slice(bias);
    }
    for b in 0..x.batch {
        for iy in 0..x.height {
            for ix in 0..x.width {
                for ky in 0..k {
                    for kx in 0..k {
                        let oy = (iy * s + ky) as isize - p as isize;
                        let ox = (ix * s + kx) as isize - p as isize;
                        if oy < 0 || ox < 0 || oy >= oh as isize || ox >= ow as isize {
                            continue;
                        }
                        for ci in 0..ci_n {
                            let v = x.data[((b * x.height + iy) * x.width + ix) * ci_n + ci];
                            for co in 0..co_n {
                                let at = ((b * oh + oy as usize) * ow + ox as usize) * co_n + co;
                                out.data[at] += v * weight[((ci * co_n + co) * k + ky) * k + kx];
                            }
                        }
                    }
                }
            }
        }
    }
    out
}

pub fn transposed_convolutions_match_the_definition() {
    // GraspNet's upsampling shapes (2 classes, kernel twice the stride) and odd ones.
    for (i, &(batch, side, ci, co, k, s, p)) in [
        (1, 7, 2, 2, 4, 2, 1),
        (2, 6, 2, 2, 16, 8, 4),
        (1, 5, 3, 4, 3, 2, 0),
        (1, 9, 2, 2, 4, 2, 0),
    ]
    .iter()
    .enumerate()
    {
        let x = maps(batch, side, ci, 50 + i as u64);
        let weight = values(ci * co * k * k, 60 + i as u64);
        let bias = values(co, 70 + i as u64);
        let deconv = grasp_kernels::Deconv::from_iokk(&weight, bias.clone(), [ci, co, k], s, p);
        let got = deconv.forward(&x);
        let want = deconv_reference(&x, &weight, &bias, [ci, co, k], s, p);
        assert_eq!((got.height, got.width), (want.height, want.width));
        let worst = worst_difference(&got, &want);
        assert!(worst < 1e-5, "case {i}: worst difference {worst}");
    }
}

/// Max pooling by its definition (padding never wins), against the kernel on channel counts
/// of whole and partial blocks of sixteen.
pub fn max_pooling_matches_the_definition() {
    for (i, &(batch, side, c, k, s, p)) in [
        (1, 12, 16, 3, 2, 1),
        (2, 9, 20, 3, 2, 1),
        (1, 8, 5, 2, 2, 0),
    ]
    .iter()
    .enumerate()
    {
        let x = maps(batch, side, c, 80 + i as u64);
        let got = grasp_kernels::max_pool(&x, k, s, p);
        for b in 0..batch {
            for oy in 0..got.height {
                for ox in 0..got.width {
                    for ch in 0..c {
                        let mut want = f32::NEG_INFINITY;
                        for y in (oy * s).saturating_sub(p)..(oy * s + k - p).min(x.height) {
                            for xx in (ox * s).saturating_sub(p)..(ox * s + k - p).min(x.width) {
                                want =
                                    want.max(x.data[((b * x.height + y) * x.width + xx) * c + ch]);
                            }
                        }
                        let at = ((b * got.height + oy) * got.width + ox) * c + ch;
                        assert_eq!(got.data[at], want, "case {i} at ({b}, {oy}, {ox}, {ch})");
                    }
                }
            }
        }
    }
}

/// Dense layers by their definition, small (one thread) and large (column blocks in parallel,
/// on rayon's threads and on a pass's team), with and without ReLU, batches.
pub fn dense_layers_match_the_definition() {
    for (i, &(batch, inputs, outputs, relu)) in [
        (1, 64, 6, false),
        (2, 1024, 1000, true),
        (1, 2048, 517, false),
        (0, 300, 3000, true),
    ]
    .iter()
    .enumerate()
    {
        let seed = 300 + 3 * i as u64;
        let layer = grasp_kernels::Dense {
            inputs,
            outputs,
            weights: values(inputs * outputs, seed),
            bias: values(outputs, seed + 1),
        };
        let x = values(batch * inputs, seed + 2);
        let mut want = vec![0.0f32; batch * outputs];
        for b in 0..batch {
            for o in 0..outputs {
                let sum: f64 = (0..inputs)
                    .map(|j| x[b * inputs + j] as f64 * layer.weights[j * outputs + o] as f64)
                    .sum::<f64>()
                    + layer.bias[o] as f64;
                want[b * outputs + o] = if relu { sum.max(0.0) } else { sum } as f32;
            }
        }
        let plain = layer.forward(&x, batch, relu);
        let teamed = grasp_kernels::with_team(|| layer.forward(&x, batch, relu));
        for (how, got) in [("plain", &plain), ("team", &teamed)] {
            assert_eq!(got.len(), want.len(), "case {i} ({how}): size");
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (g - w).abs())
                .fold(0.0f32, f32::max);
            let tolerance = 1e-5 * inputs as f32;
            assert!(
                worst <= tolerance,
                "case {i} ({how}): worst difference {worst} (tolerance {tolerance})"
            );
        }
    }
}
