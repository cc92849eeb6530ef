//! Gathered linear interpolation, the horizontal step of the pre-processing's crop-and-resize.

/// Pairs of taps into some values and the fraction between them, checked once for all the
/// rows [`Taps::mix`] is then run on.
#[derive(Debug, Clone)]
pub struct Taps {
    lo: Vec<u32>,
    hi: Vec<u32>,
    frac: Vec<f32>,
    /// One past the highest tap: the fewest values the taps can be used on.
    reach: usize,
}

impl Taps {
    /// # Panics
    /// If the three lengths differ.
    pub fn new(lo: Vec<u32>, hi: Vec<u32>, frac: Vec<f32>) -> Self {
        assert!(
            lo.len() == hi.len() && lo.len() == frac.len(),
            "one tap pair and fraction per output"
        );
        let reach = lo
            .iter()
            .chain(&hi)
            .map(|&i| i as usize + 1)
            .max()
            .unwrap_or(0);
        Self {
            lo,
            hi,
            frac,
            reach,
        }
    }

    pub fn len(&self) -> usize {
        self.lo.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lo.is_empty()
    }

    /// `out[i] = values[lo[i]] * (1 - frac[i]) + values[hi[i]] * frac[i]` for every `i`,
    /// sixteen at a time with AVX-512 gathers where the CPU has them (the same numbers either way).
    ///
    /// # Panics
    /// If `out` is not one per tap pair or a tap lies outside `values`.
    pub fn mix(&self, values: &[f32], out: &mut [f32]) {
        assert_eq!(out.len(), self.len(), "one output per tap pair");
        assert!(
            self.reach <= values.len(),
            "taps reach {} values, not {}",
            self.reach,
            values.len()
        );
        let (lo, hi, frac) = (&self.lo, &self.hi, &self.frac);
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if crate::packed::available() && values.len() <= i32::MAX as usize {
            // SAFETY: AVX-512F is present, and every tap lies in `values` (`reach`), whose
            // length fits the gathers' signed 32-bit indices.
            done = unsafe { mix_avx512(values, lo, hi, frac, out) };
        }
        for i in done..out.len() {
            out[i] = values[lo[i] as usize] * (1.0 - frac[i]) + values[hi[i] as usize] * frac[i];
        }
    }
}

/// The whole blocks of sixteen of [`Taps::mix`]; returns how many outputs it wrote.
///
/// # Safety
/// AVX-512F must be present and every `lo[i]`, `hi[i]` less than `values.len()` <= `i32::MAX`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn mix_avx512(
    values: &[f32],
    lo: &[u32],
    hi: &[u32],
    frac: &[f32],
    out: &mut [f32],
) -> usize {
    use std::arch::x86_64::*;
    let blocks = out.len() / 16;
    let one = _mm512_set1_ps(1.0);
    for b in 0..blocks {
        let at = b * 16;
        // SAFETY (all loads and stores): `at + 16 <= len` of every slice; the gathers read
        // `values` at checked taps.
        unsafe {
            let l = _mm512_loadu_si512(lo.as_ptr().add(at).cast());
            let h = _mm512_loadu_si512(hi.as_ptr().add(at).cast());
            let a = _mm512_loadu_ps(frac.as_ptr().add(at));
            let vl = _mm512_i32gather_ps::<4>(l, values.as_ptr());
            let vh = _mm512_i32gather_ps::<4>(h, values.as_ptr());
            // Multiplies and an add, not a fused multiply-add: the scalar tail's rounding.
            let mixed = _mm512_add_ps(
                _mm512_mul_ps(vl, _mm512_sub_ps(one, a)),
                _mm512_mul_ps(vh, a),
            );
            _mm512_storeu_ps(out.as_mut_ptr().add(at), mixed);
        }
    }
    blocks * 16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gathered_blocks_and_tail_match_the_formula_bit_for_bit() {
        let values: Vec<f32> = (0..300).map(|i| (i as f32 * 0.37).sin() * 5.0).collect();
        for n in [0, 1, 15, 16, 17, 112, 113] {
            let lo: Vec<u32> = (0..n).map(|i| (i * 263 % 299) as u32).collect();
            let hi: Vec<u32> = lo.iter().map(|&l| l + 1).collect();
            let frac: Vec<f32> = (0..n).map(|i| (i as f32 * 0.123).fract()).collect();
            let mut out = vec![f32::NAN; n];
            Taps::new(lo.clone(), hi.clone(), frac.clone()).mix(&values, &mut out);
            for i in 0..n {
                let (l, h) = (values[lo[i] as usize], values[hi[i] as usize]);
                let want = l * (1.0 - frac[i]) + h * frac[i];
                assert_eq!(out[i].to_bits(), want.to_bits(), "output {i} of {n}");
            }
        }
    }

    #[test]
    #[should_panic(expected = "taps reach 5 values, not 4")]
    fn a_tap_past_the_values_is_refused() {
        let mut out = [0.0; 16];
        let mut hi = vec![1u32; 16];
        hi[9] = 4;
        Taps::new(vec![0; 16], hi, vec![0.5; 16]).mix(&[1.0, 2.0, 3.0, 4.0], &mut out);
    }
}
