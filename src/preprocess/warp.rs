use super::holes::fill_holes_in;
use super::{add_normals, channel, has_holes, intrinsics_or_default, PlanarImage};
use crate::frame::{DepthImage, Intrinsics, RgbdFrame};
use crate::geometry::GraspRect;
use grasp_kernels::resample::Taps;
use image::RgbImage;
use multiversion::multiversion;
use std::borrow::Cow;
use std::sync::OnceLock;

/// A square crop of a frame, turned and resized: output pixel centres map to source pixels by
/// `source = center + R(-angle) * offset`, where `offset` is the output pixel's offset from the
/// output centre scaled by `size / output`. So the output shows the source turned by `angle`.
/// With `angle = 0` this is the plain crop-and-resize used at inference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropWarp {
    /// Source pixel at the centre of the output.
    pub center: [f64; 2],
    /// Side of the square crop in source pixels.
    pub size: f64,
    /// Rotation of the content (radians, image coordinates).
    pub angle: f64,
    /// Side of the output in pixels.
    pub output: u32,
}

impl CropWarp {
    /// The crop of side `size` centred on `center`, unrotated.
    pub fn crop(center: [f64; 2], size: f64, output: u32) -> Self {
        Self {
            center,
            size,
            angle: 0.0,
            output,
        }
    }

    fn scale(&self) -> f64 {
        self.size / f64::from(self.output)
    }

    /// Source pixel coordinates of output pixel (u, v).
    pub fn to_source(&self, u: f64, v: f64) -> [f64; 2] {
        let s = self.scale();
        let half = self.size / 2.0;
        let (ox, oy) = ((u + 0.5) * s - half, (v + 0.5) * s - half);
        let (sin, cos) = self.angle.sin_cos();
        [
            self.center[0] + cos * ox + sin * oy,
            self.center[1] - sin * ox + cos * oy,
        ]
    }

    /// The affine map source -> output (`[[a, b, tx], [c, d, ty]]`), for moving rectangles.
    pub fn source_to_output(&self) -> [[f64; 3]; 2] {
        let inv_s = 1.0 / self.scale();
        let (sin, cos) = self.angle.sin_cos();
        let (a, b, c, d) = (cos * inv_s, -sin * inv_s, sin * inv_s, cos * inv_s);
        let off = self.size / 2.0 * inv_s - 0.5;
        let [px, py] = self.center;
        [[a, b, off - a * px - b * py], [c, d, off - c * px - d * py]]
    }

    /// The affine map output -> source, for mapping predictions back to the frame.
    pub fn output_to_source(&self) -> [[f64; 3]; 2] {
        let o = self.to_source(0.0, 0.0);
        let ex = self.to_source(1.0, 0.0);
        let ey = self.to_source(0.0, 1.0);
        [
            [ex[0] - o[0], ey[0] - o[0], o[0]],
            [ex[1] - o[1], ey[1] - o[1], o[1]],
        ]
    }

    /// Integer source bounds `[x0, y0, x1, y1)`, clamped to a `w x h` frame, of the square the
    /// output covers (its outer pixel edges), widened by `margin` pixels.
    pub fn source_bounds(&self, margin: f64, w: u32, h: u32) -> [u32; 4] {
        let n = f64::from(self.output);
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for (u, v) in [
            (-0.5, -0.5),
            (n - 0.5, -0.5),
            (-0.5, n - 0.5),
            (n - 0.5, n - 0.5),
        ] {
            let c = self.to_source(u, v);
            for i in 0..2 {
                lo[i] = lo[i].min(c[i]);
                hi[i] = hi[i].max(c[i]);
            }
        }
        let clamp = |v: f64, n: u32| (v.max(0.0) as u32).min(n);
        [
            clamp((lo[0] - margin).floor(), w),
            clamp((lo[1] - margin).floor(), h),
            clamp((hi[0] + margin).ceil(), w),
            clamp((hi[1] + margin).ceil(), h),
        ]
    }

    /// A rectangle of the source in output pixels.
    pub fn rect_to_output(&self, r: &GraspRect) -> GraspRect {
        r.transformed(&self.source_to_output())
    }

    /// A rectangle of the output in source pixels.
    pub fn rect_to_source(&self, r: &GraspRect) -> GraspRect {
        r.transformed(&self.output_to_source())
    }

    /// Intrinsics of the output. Exact for square pixels: turning an image about any point is a turn
    /// about the principal point plus a shift, and a shift moves only the principal point.
    pub fn intrinsics(&self, k: &Intrinsics) -> Intrinsics {
        let m = self.source_to_output();
        let s = self.scale();
        Intrinsics {
            fx: k.fx / s,
            fy: k.fy / s,
            cx: m[0][0] * k.cx + m[0][1] * k.cy + m[0][2],
            cy: m[1][0] * k.cx + m[1][1] * k.cy + m[1][2],
        }
    }
}

/// Bilinear weights at (x, y), clamped to the edges of a `w x h` image: the four neighbours'
/// indices and the fractions along x and y, shared by every plane sampled there.
#[derive(Clone, Copy)]
struct Bilinear {
    i00: usize,
    i10: usize,
    i01: usize,
    i11: usize,
    ax: f32,
    ay: f32,
}

/// Along one side of `n` pixels, the two neighbours of position `p` (clamped to the edges) and
/// the fraction between them.
#[derive(Clone, Copy)]
struct AxisTaps {
    lo: usize,
    hi: usize,
    frac: f32,
}

impl AxisTaps {
    fn at(n: usize, p: f64) -> Self {
        let p = p.clamp(0.0, (n - 1) as f64);
        let lo = p as usize; // non-negative, so truncation is floor
        Self {
            lo,
            hi: (lo + 1).min(n - 1),
            frac: (p - lo as f64) as f32,
        }
    }
}

impl Bilinear {
    fn at(w: usize, h: usize, x: f64, y: f64) -> Self {
        let (x, y) = (AxisTaps::at(w, x), AxisTaps::at(h, y));
        Self {
            i00: y.lo * w + x.lo,
            i10: y.lo * w + x.hi,
            i01: y.hi * w + x.lo,
            i11: y.hi * w + x.hi,
            ax: x.frac,
            ay: y.frac,
        }
    }

    /// The sample of a plane read through `at(pixel index)`.
    #[inline(always)]
    fn sample(&self, at: impl Fn(usize) -> f32) -> f32 {
        self.mix([at(self.i00), at(self.i10), at(self.i01), at(self.i11)])
    }

    /// The sample from the four neighbours' values (in the order of their indices).
    #[inline(always)]
    fn mix(&self, [v00, v10, v01, v11]: [f32; 4]) -> f32 {
        let (ax, ay) = (self.ax, self.ay);
        (v00 * (1.0 - ax) + v10 * ax) * (1.0 - ay) + (v01 * (1.0 - ax) + v11 * ax) * ay
    }
}

/// A frame converted once for any number of warps: colour as it came (read as 0..1 floats when
/// sampled, so no whole-frame conversion) and depth as it came, its holes filled over the whole
/// frame only once a warp's window has one. Push-pull keeps every valid pixel's value, so a
/// window without holes reads the same numbers from either; a frame whose crops are hole-free
/// (most frames, and both real Cornell frames) is never scanned or filled outside them.
#[derive(Debug, Clone)]
pub struct PreparedFrame<'a> {
    rgb: Cow<'a, [u8]>,
    depth: Cow<'a, [f32]>,
    /// The whole frame's depth with its holes filled, made on first need.
    filled: OnceLock<Vec<f32>>,
    /// `depth` is known to have no holes.
    hole_free: bool,
    /// The frame had depth; without it `depth` is zeros and the depth channels are blanked.
    has_depth: bool,
    width: u32,
    height: u32,
    intrinsics: Option<Intrinsics>,
}

/// A frame's depth with its holes filled, kept where the frame has depth with holes (a frame
/// without holes is read as it is): what [`PreparedFrame::with_filled`] borrows.
#[derive(Debug, Clone, Default)]
pub struct FilledDepth(Option<Vec<f32>>);

impl FilledDepth {
    pub fn of(frame: &RgbdFrame) -> Self {
        let depth = frame.depth.as_raw();
        let (w, h) = (frame.depth.width() as usize, frame.depth.height() as usize);
        Self((frame.has_depth() && has_holes(depth)).then(|| fill_holes_in(depth, w, h)))
    }

    /// Puts the filled depth into `frame` itself (the frame this was made [`FilledDepth::of`]),
    /// leaving nothing beside it: for frames that are only ever read filled.
    pub fn move_into(&mut self, frame: &mut RgbdFrame) {
        if let Some(values) = self.0.take() {
            let (w, h) = frame.depth.dimensions();
            frame.depth = DepthImage::from_raw(w, h, values).expect("filled from this frame");
        }
    }

    /// Holds no depth: the frame is read as it is.
    pub fn is_empty(&self) -> bool {
        self.0.is_none()
    }
}

impl<'a> PreparedFrame<'a> {
    pub fn new(frame: &'a RgbdFrame) -> Self {
        let has_depth = frame.has_depth();
        let depth = if has_depth {
            Cow::Borrowed(frame.depth.as_raw().as_slice())
        } else {
            // A flat plane (valid, hole-free) to warp; what the network sees of it is blanked.
            Cow::Owned(vec![1.0; frame.depth.as_raw().len()])
        };
        Self {
            rgb: Cow::Borrowed(frame.rgb.as_raw()),
            depth,
            filled: OnceLock::new(),
            hole_free: !has_depth,
            has_depth,
            width: frame.depth.width(),
            height: frame.depth.height(),
            intrinsics: frame.intrinsics,
        }
    }

    /// `frame` prepared with its holes filled beforehand (`filled` is [`FilledDepth::of`] the
    /// same frame): every warp reads hole-free depth and nothing of the frame is copied, so a
    /// frame kept for many warps (training) is held once and filled once.
    pub fn with_filled(frame: &'a RgbdFrame, filled: &'a FilledDepth) -> Self {
        let mut prepared = Self::new(frame);
        if prepared.has_depth {
            if let Some(depth) = &filled.0 {
                debug_assert_eq!(depth.len(), prepared.depth.len(), "another frame's depth");
                prepared.depth = Cow::Borrowed(depth);
            }
            prepared.hole_free = true;
        }
        prepared
    }

    /// The depth a warp reads: as it came where the warp's window (with the bilinear taps'
    /// margin) has no hole, else the whole frame filled.
    fn depth_for(&self, warp: &CropWarp) -> &[f32] {
        if let Some(filled) = self.filled.get() {
            return filled;
        }
        if self.hole_free {
            return &self.depth;
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let [x0, y0, x1, y1] = warp
            .source_bounds(1.0, self.width, self.height)
            .map(|v| v as usize);
        let window_has_holes = (y0..y1).any(|y| has_holes(&self.depth[y * w + x0..y * w + x1]));
        if window_has_holes {
            self.filled.get_or_init(|| fill_holes_in(&self.depth, w, h))
        } else {
            &self.depth
        }
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    /// Whether the frame had depth (else its depth channels carry nothing: see
    /// [`blank_depth_channels`](super::blank_depth_channels)).
    pub fn has_depth(&self) -> bool {
        self.has_depth
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// The seven-channel input seen through `warp`: colour and depth resampled bilinearly, normals
    /// computed on the warped depth with the warped intrinsics.
    pub fn warp(&self, warp: &CropWarp) -> PlanarImage {
        let (w, h) = (self.width as usize, self.height as usize);
        let depth = self.depth_for(warp);
        warp_planes(&self.rgb, depth, w, h, self.intrinsics, warp)
    }
}

impl PreparedFrame<'_> {
    /// The network input seen through `warp`, standardised with `stats`, its depth channels
    /// blanked when the frame has no depth: what inference feeds the network.
    pub fn standardised_input(&self, warp: &CropWarp, stats: &super::ChannelStats) -> PlanarImage {
        let mut input = self.warp(warp);
        stats.standardise(&mut input);
        if !self.has_depth {
            super::blank_depth_channels(&mut input);
        }
        input
    }
}

/// Warps a frame into the seven-channel input (see [`PreparedFrame::warp`]).
pub fn warp_frame(frame: &RgbdFrame, warp: &CropWarp) -> PlanarImage {
    PreparedFrame::new(frame).warp(warp)
}

/// `v / 255` for every 8-bit value (a table: three divisions per tap cost more than the rest).
static UNIT: [f32; 256] = {
    let mut t = [0.0; 256];
    let mut v = 0;
    while v < 256 {
        t[v] = v as f32 / 255.0;
        v += 1;
    }
    t
};

/// [`PreparedFrame::warp`] on interleaved 8-bit RGB and hole-free depth.
fn warp_planes(
    rgb: &[u8],
    depth: &[f32],
    w: usize,
    h: usize,
    intrinsics: Option<Intrinsics>,
    warp: &CropWarp,
) -> PlanarImage {
    let n = warp.output as usize;
    let mut out = PlanarImage::zeros(channel::COUNT, n, n);
    let (rgb_planes, rest) = out.data.split_at_mut(3 * n * n);
    let out_depth = &mut rest[..n * n];
    // Source position of output pixel (u, v) = origin + u * du + v * dv (the warp is affine).
    let origin = warp.to_source(0.0, 0.0);
    let step = |p: [f64; 2]| [p[0] - origin[0], p[1] - origin[1]];
    let du = step(warp.to_source(1.0, 0.0));
    let dv = step(warp.to_source(0.0, 1.0));
    if du[1] == 0.0 && dv[0] == 0.0 {
        // Unturned (every inference crop): x depends on u only and y on v only. Per output row,
        // its two source rows are blended over the columns the crop reads (contiguous, so the
        // loop vectorises), then each output pixel mixes its two columns of that blend: the
        // bilinear sample below with its two 1-D steps in the other order (equal within rounding).
        let columns: Vec<AxisTaps> = (0..n)
            .map(|u| AxisTaps::at(w, origin[0] + u as f64 * du[0]))
            .collect();
        let x0 = columns.iter().map(|c| c.lo).min().unwrap_or(0);
        let span = columns.iter().map(|c| c.hi + 1).max().unwrap_or(1) - x0;
        let taps = Taps::new(
            columns.iter().map(|c| (c.lo - x0) as u32).collect(),
            columns.iter().map(|c| (c.hi - x0) as u32).collect(),
            columns.iter().map(|c| c.frac).collect(),
        );
        let mut blend = vec![0.0f32; 4 * span];
        let (r_plane, rest) = rgb_planes.split_at_mut(n * n);
        let (g_plane, b_plane) = rest.split_at_mut(n * n);
        for v in 0..n {
            let row = AxisTaps::at(h, origin[1] + v as f64 * dv[1]);
            let colour_row = |y: usize| &rgb[(y * w + x0) * 3..][..3 * span];
            let depth_row = |y: usize| &depth[y * w + x0..][..span];
            blend_rows(
                [colour_row(row.lo), colour_row(row.hi)],
                [depth_row(row.lo), depth_row(row.hi)],
                row.frac,
                &mut blend,
            );
            let at = v * n..(v + 1) * n;
            mix_columns(
                &blend,
                &taps,
                [
                    &mut r_plane[at.clone()],
                    &mut g_plane[at.clone()],
                    &mut b_plane[at.clone()],
                    &mut out_depth[at],
                ],
            );
        }
    } else {
        for v in 0..n {
            for u in 0..n {
                let (uf, vf) = (u as f64, v as f64);
                let x = origin[0] + uf * du[0] + vf * dv[0];
                let y = origin[1] + uf * du[1] + vf * dv[1];
                let b = Bilinear::at(w, h, x, y);
                sample_pixel(rgb, depth, rgb_planes, out_depth, v * n + u, &b);
            }
        }
    }
    let k = warp.intrinsics(&intrinsics_or_default(intrinsics, w as u32, h as u32));
    add_normals(&mut out, &k);
    out
}

/// Two source rows (interleaved 8-bit colour, and depth) blended `ay` of the way from the first
/// to the second, into four planes of the span (R, G, B as 0..1, depth) in `out`.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn blend_rows(rgb: [&[u8]; 2], depth: [&[f32]; 2], ay: f32, out: &mut [f32]) {
    let span = depth[0].len();
    let (colour, out_depth) = out.split_at_mut(3 * span);
    let (r, rest) = colour.split_at_mut(span);
    let (g, b) = rest.split_at_mut(span);
    let mix = |a: f32, b: f32| a * (1.0 - ay) + b * ay;
    // Colour to 0..1 folded into the weights (no division per value).
    let (w0, w1) = ((1.0 - ay) / 255.0, ay / 255.0);
    let unit_mix = |a: u8, b: u8| f32::from(a) * w0 + f32::from(b) * w1;
    for (((p0, p1), (r, g)), b) in rgb[0]
        .chunks_exact(3)
        .zip(rgb[1].chunks_exact(3))
        .zip(r.iter_mut().zip(g.iter_mut()))
        .zip(b.iter_mut())
    {
        *r = unit_mix(p0[0], p1[0]);
        *g = unit_mix(p0[1], p1[1]);
        *b = unit_mix(p0[2], p1[2]);
    }
    for ((o, &d0), &d1) in out_depth.iter_mut().zip(depth[0]).zip(depth[1]) {
        *o = mix(d0, d1);
    }
}

/// Each output pixel of one row of the four planes from its two columns of `blend` (four planes
/// of the span, as [`blend_rows`] leaves them).
fn mix_columns(blend: &[f32], taps: &Taps, out: [&mut [f32]; 4]) {
    for (plane, out) in blend.chunks_exact(blend.len() / 4).zip(out) {
        taps.mix(plane, out);
    }
}

/// Output pixel `i` of the colour planes (each `out_depth.len()` long) and the depth plane,
/// sampled at `b` (turned crops, pixel by pixel).
#[inline(always)]
fn sample_pixel(
    rgb: &[u8],
    depth: &[f32],
    rgb_planes: &mut [f32],
    out_depth: &mut [f32],
    i: usize,
    b: &Bilinear,
) {
    let plane = out_depth.len();
    let pixel = |p: usize| &rgb[p * 3..p * 3 + 3];
    let taps = [pixel(b.i00), pixel(b.i10), pixel(b.i01), pixel(b.i11)];
    for c in 0..3 {
        rgb_planes[c * plane + i] = b.mix(taps.map(|t| UNIT[usize::from(t[c])]));
    }
    out_depth[i] = b.sample(|p| depth[p]);
}

/// Nearest-pixel resample of a colour image through a warp, for drawing and tests.
pub fn warp_rgb_nearest(rgb: &RgbImage, warp: &CropWarp) -> RgbImage {
    let n = warp.output;
    RgbImage::from_fn(n, n, |u, v| {
        let [x, y] = warp.to_source(f64::from(u), f64::from(v));
        let x = (x.round().max(0.0) as u32).min(rgb.width() - 1);
        let y = (y.round().max(0.0) as u32).min(rgb.height() - 1);
        *rgb.get_pixel(x, y)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_are_inverse() {
        let w = CropWarp {
            center: [330.0, 250.0],
            size: 320.0,
            angle: 0.2,
            output: 224,
        };
        let f = w.source_to_output();
        let src = w.to_source(17.0, 100.0);
        let u = f[0][0] * src[0] + f[0][1] * src[1] + f[0][2];
        let v = f[1][0] * src[0] + f[1][1] * src[1] + f[1][2];
        assert!((u - 17.0).abs() < 1e-9 && (v - 100.0).abs() < 1e-9);
        let r = GraspRect::new(300.0, 260.0, 60.0, 20.0, 0.5);
        let back = w.rect_to_source(&w.rect_to_output(&r));
        assert!((back.x - r.x).abs() < 1e-9 && (back.angle - r.angle).abs() < 1e-9);
        assert!((back.width - r.width).abs() < 1e-9);
        let out = w.rect_to_output(&r);
        assert!((out.angle - 0.7).abs() < 1e-9);
        assert!((out.width - 60.0 * 224.0 / 320.0).abs() < 1e-9);
    }

    #[test]
    fn warps_sample_each_output_pixel_at_its_source_position() {
        // A frame with texture and a depth ramp with holes (filled by `PreparedFrame`).
        let (w, h) = (97u32, 73u32);
        let rgb = RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 7 + y) as u8, (x * y) as u8, (255 - x * 3) as u8])
        });
        let depth = crate::frame::DepthImage::from_fn(w, h, |x, y| {
            let z = 0.5 + 0.004 * x as f32 + 0.002 * y as f32;
            image::Luma([if (x + 2 * y) % 23 == 0 { f32::NAN } else { z }])
        });
        let frame = RgbdFrame::new(rgb, depth, None).unwrap();
        let prepared = PreparedFrame::new(&frame);
        let filled = crate::preprocess::fill_holes(&frame.depth);
        // Unturned (columns and rows worked out once), turned (per pixel), partly outside.
        for (center, size, angle, output) in [
            ([48.0, 36.0], 60.0, 0.0, 32),
            ([10.3, 60.7], 41.5, 0.0, 45),
            ([50.0, 30.0], 50.0, 0.4, 40),
        ] {
            let warp = CropWarp {
                angle,
                ..CropWarp::crop(center, size, output)
            };
            let out = prepared.warp(&warp);
            let n = output as usize;
            for v in 0..n {
                for u in 0..n {
                    let [x, y] = warp.to_source(u as f64, v as f64);
                    let b = Bilinear::at(w as usize, h as usize, x, y);
                    let mut expect: Vec<f32> = (0..3)
                        .map(|c| b.sample(|p| f32::from(prepared.rgb[p * 3 + c]) / 255.0))
                        .collect();
                    expect.push(b.sample(|p| filled.as_raw()[p]));
                    for (c, e) in expect.iter().enumerate() {
                        let got = out.at(c, u, v);
                        assert!(
                            (got - e).abs() < 1e-5,
                            "{angle} ({u}, {v}) plane {c}: {got} vs {e}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn holes_are_filled_only_for_windows_that_have_one_with_the_same_numbers() {
        let (w, h) = (120u32, 90u32);
        let rgb = RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, (x ^ y) as u8]));
        // A hole in the top left corner, and a column of holes at x = 100, which only the
        // bilinear taps of the right edge of `edge` below reach (its pixel centres end at 99.5).
        let depth = crate::frame::DepthImage::from_fn(w, h, |x, y| {
            let z = 0.6 + 0.003 * x as f32 - 0.001 * y as f32;
            let hole = (x < 12 && y < 10) || (x == 100 && (40..60).contains(&y));
            image::Luma([if hole { f32::NAN } else { z }])
        });
        let frame = RgbdFrame::new(rgb, depth, None).unwrap();
        let filled = RgbdFrame::new(
            frame.rgb.clone(),
            crate::preprocess::fill_holes(&frame.depth),
            None,
        )
        .unwrap();
        let bits = |p: &PlanarImage| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let away = CropWarp::crop([50.0, 60.0], 30.0, 24);
        let over = CropWarp::crop([15.0, 15.0], 30.0, 24);
        let prepared = PreparedFrame::new(&frame);
        let reference = PreparedFrame::new(&filled);
        assert_eq!(bits(&prepared.warp(&away)), bits(&reference.warp(&away)));
        assert!(prepared.filled.get().is_none(), "no window with a hole yet");
        assert_eq!(bits(&prepared.warp(&over)), bits(&reference.warp(&over)));
        assert!(prepared.filled.get().is_some());
        assert_eq!(bits(&prepared.warp(&away)), bits(&reference.warp(&away)));
        let edge = CropWarp::crop([80.0, 50.0], 40.0, 40);
        let fresh = PreparedFrame::new(&frame);
        assert_eq!(bits(&fresh.warp(&edge)), bits(&reference.warp(&edge)));
        assert!(fresh.filled.get().is_some(), "the taps' margin counts");
        // Filled beforehand (training): once, whatever the windows; the frame is borrowed.
        let filled_depth = FilledDepth::of(&frame);
        let prefilled = PreparedFrame::with_filled(&frame, &filled_depth);
        assert!(prefilled.hole_free && !has_holes(&prefilled.depth));
        assert!(
            matches!(prefilled.rgb, Cow::Borrowed(_))
                && matches!(prefilled.depth, Cow::Borrowed(_))
        );
        for warp in [away, over, edge] {
            assert_eq!(bits(&prefilled.warp(&warp)), bits(&reference.warp(&warp)));
        }
        // A frame without holes needs no second depth.
        assert!(FilledDepth::of(&filled).is_empty());
    }

    #[test]
    fn plain_crop_keeps_intrinsics_consistent() {
        let k = Intrinsics::KINECT;
        let w = CropWarp::crop([319.5, 239.5], 320.0, 160);
        let k2 = w.intrinsics(&k);
        assert!((k2.fx - 262.5).abs() < 1e-9);
        assert!((k2.cx - 79.5).abs() < 1e-9 && (k2.cy - 79.5).abs() < 1e-9);
    }
}
