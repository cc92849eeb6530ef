//! burn-flex tensors as f32 slices and back: what our training operations (`conv_op`,
//! `batch_norm_op`) hand to and take from `grasp_kernels`.

use burn::backend::flex::FlexTensor;
use burn::tensor::{Shape, TensorData};
use std::borrow::Cow;

/// The tensor's floats in row-major order (a copy only where its layout is not contiguous).
pub(super) fn floats(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(
            t.to_contiguous()
                .as_slice::<f32>()
                .expect("contiguous")
                .to_vec(),
        ),
    }
}

/// A contiguous tensor that takes ownership of `values`.
pub(super) fn tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// Largest absolute difference over the largest magnitude of `want`: the parity tests' measure.
#[cfg(test)]
pub(super) fn rel_diff<const D: usize>(
    got: burn::prelude::Tensor<D>,
    want: burn::prelude::Tensor<D>,
) -> f32 {
    assert_eq!(got.dims(), want.dims());
    let scale = want.clone().abs().max().into_scalar::<f32>();
    let diff = (got - want).abs().max().into_scalar::<f32>();
    diff / scale.max(f32::MIN_POSITIVE)
}
