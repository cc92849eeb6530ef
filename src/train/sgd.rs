//! SGD with weight decay and (Nesterov) momentum as one pass over each parameter on the CPU.
//!
//! burn's `Sgd` takes nine element-wise operations a parameter, each into a fresh buffer: for the
//! full presets' 50-80 M parameters that is gigabytes of traffic and page faults a step. This
//! optimizer does the same arithmetic, operation for operation in f32 (so the same bits), in one
//! loop over the host buffers; on other devices it runs burn's operations. Its state has burn's
//! names (`momentum.velocity`), so checkpoints of either read as the other's.

use burn::optim::{join_path, LearningRate, Optimizer, RecordState, StateSink, StateSource};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

/// The hyper-parameters: `velocity = g + momentum velocity` (burn's momentum with no dampening)
/// on the decayed gradient `g = weight_decay p + grad`, the step `momentum velocity + g` with
/// Nesterov (else the velocity), `p - lr step`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedSgd {
    pub momentum: Option<f32>,
    pub nesterov: bool,
    pub weight_decay: Option<f32>,
}

/// The momentum buffer of one parameter (none before its first step or without momentum).
#[derive(Clone)]
pub struct FusedSgdState<const D: usize> {
    pub velocity: Option<Tensor<D>>,
}

/// Where burn's `SgdState` keeps the buffer: `momentum.velocity` under the parameter's prefix.
const MOMENTUM: &str = "momentum";
const VELOCITY: &str = "velocity";

impl<const D: usize> RecordState for FusedSgdState<D> {
    fn state_flatten(&self, prefix: &str, out: &mut StateSink) {
        if let Some(v) = &self.velocity {
            out.push_tensor(&join_path(prefix, MOMENTUM), VELOCITY, v.to_data());
        }
    }

    fn state_unflatten(prefix: &str, src: &mut StateSource, device: &Device) -> Option<Self> {
        let velocity = src
            .take_tensor(&join_path(prefix, MOMENTUM), VELOCITY)
            .map(|data| Tensor::from_data(data, device));
        Some(Self { velocity })
    }
}

/// Elements a rayon task updates at once.
const CHUNK: usize = 1 << 15;

/// Whether `device` keeps its tensors in host memory, where the fused loop can reach them.
fn on_host(device: &Device) -> bool {
    #[allow(deprecated)] // burn-ndarray is kept working beside burn-flex
    let ndarray = Device::ndarray();
    *device == Device::flex() || *device == ndarray
}

fn host_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("parameters are f32")
}

impl FusedSgd {
    /// burn's operations, for devices whose buffers are not in host memory.
    fn step_on_device<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        mut grad: Tensor<D>,
        velocity: Option<Tensor<D>>,
    ) -> (Tensor<D>, Option<Tensor<D>>) {
        if let Some(wd) = self.weight_decay {
            grad = tensor.clone().mul_scalar(wd).add(grad);
        }
        let mut next_velocity = None;
        if let Some(m) = self.momentum {
            let v = match velocity {
                Some(v) => grad.clone().add(v.mul_scalar(m)),
                None => grad.clone(),
            };
            grad = if self.nesterov {
                v.clone().mul_scalar(m).add(grad)
            } else {
                v.clone()
            };
            next_velocity = Some(v);
        }
        (tensor - grad.mul_scalar(lr), next_velocity)
    }

    /// The same arithmetic in one pass over host buffers.
    fn step_on_host<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        velocity: Option<Tensor<D>>,
    ) -> (Tensor<D>, Option<Tensor<D>>) {
        let device = tensor.device();
        let shape = tensor.shape();
        let mut p = host_vec(tensor);
        let g = host_vec(grad);
        let lr = lr as f32;
        let first = velocity.is_none();
        let mut v = match (self.momentum, velocity) {
            (Some(_), Some(v)) => host_vec(v),
            (Some(_), None) => vec![0.0; p.len()],
            (None, _) => Vec::new(),
        };
        let (wd, momentum, nesterov) = (self.weight_decay, self.momentum, self.nesterov);
        let update = |p: &mut [f32], g: &[f32], mut v: Option<&mut [f32]>| {
            for i in 0..p.len() {
                let mut d = g[i];
                if let Some(wd) = wd {
                    d += p[i] * wd;
                }
                if let (Some(m), Some(v)) = (momentum, v.as_deref_mut()) {
                    let vel = if first { d } else { d + v[i] * m };
                    v[i] = vel;
                    d = if nesterov { vel * m + d } else { vel };
                }
                p[i] -= d * lr;
            }
        };
        if momentum.is_some() {
            p.par_chunks_mut(CHUNK)
                .zip(g.par_chunks(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .for_each(|((p, g), v)| update(p, g, Some(v)));
        } else {
            p.par_chunks_mut(CHUNK)
                .zip(g.par_chunks(CHUNK))
                .for_each(|(p, g)| update(p, g, None));
        }
        let back = |x: Vec<f32>| Tensor::<D>::from_data(TensorData::new(x, shape.clone()), &device);
        let velocity = momentum.map(|_| back(v));
        (back(p), velocity)
    }
}

impl Optimizer for FusedSgd {
    type State<const D: usize> = FusedSgdState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let velocity = state.and_then(|s| s.velocity);
        let (tensor, velocity) = if on_host(&tensor.device()) {
            self.step_on_host(lr, tensor, grad, velocity)
        } else {
            self.step_on_device(lr, tensor, grad, velocity)
        };
        (tensor, Some(FusedSgdState { velocity }))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        FusedSgdState {
            velocity: state.velocity.map(|v| v.to_device(device)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::decay::WeightDecayConfig;
    use burn::optim::momentum::MomentumConfig;
    use burn::optim::{GradientsParams, ModuleOptimizer, SgdConfig};

    fn burn_sgd(nesterov: bool) -> ModuleOptimizer {
        SgdConfig::new()
            .with_momentum(Some(MomentumConfig {
                momentum: 0.9,
                dampening: 0.0,
                nesterov,
            }))
            .with_weight_decay(Some(WeightDecayConfig::new(1e-2)))
            .init()
    }

    fn fused(nesterov: bool) -> ModuleOptimizer {
        ModuleOptimizer::from(FusedSgd {
            momentum: Some(0.9),
            nesterov,
            weight_decay: Some(1e-2),
        })
    }

    /// Steps `from..to` of a run, each on its own random batch.
    fn steps(
        optim: &mut ModuleOptimizer,
        mut layer: Linear,
        from: u64,
        to: u64,
        device: &Device,
    ) -> Linear {
        for k in from..to {
            // Batches from a formula: the device generator's first draws are not repeatable.
            let x: Vec<f32> = (0..24)
                .map(|i| (i as f32 * 0.37 + k as f32 * 1.3).sin())
                .collect();
            let x = Tensor::<2>::from_data(TensorData::new(x, [4, 6]), device);
            let loss = layer.forward(x).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &layer);
            layer = optim.step(0.05, layer, grads);
        }
        layer
    }

    fn values(layer: &Linear) -> Vec<f32> {
        let mut v = layer.weight.val().into_data().try_to_vec::<f32>().unwrap();
        v.extend(
            layer
                .bias
                .as_ref()
                .unwrap()
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        );
        v
    }

    /// Five steps of the fused optimizer give burn's `Sgd`'s weights bit for bit, with and
    /// without Nesterov; and burn's state, saved after three steps, carries on in the fused one.
    #[test]
    fn fused_steps_are_burns_sgd_bit_for_bit_and_read_its_state() {
        let device = Device::flex().autodiff();
        device.seed(7);
        let start = LinearConfig::new(6, 5).init(&device);
        for nesterov in [false, true] {
            let a = steps(&mut burn_sgd(nesterov), start.clone(), 0, 5, &device);
            let b = steps(&mut fused(nesterov), start.clone(), 0, 5, &device);
            assert_eq!(values(&a), values(&b), "nesterov {nesterov}");
            assert_ne!(values(&a), values(&start));

            let mut theirs = burn_sgd(nesterov);
            let half = steps(&mut theirs, start.clone(), 0, 3, &device);
            let mut ours = fused(nesterov).load_record(theirs.to_record());
            let c = steps(&mut ours, half, 3, 5, &device);
            assert_eq!(values(&c), values(&a), "resumed, nesterov {nesterov}");
        }
    }

    /// The path for GPU devices (burn's operations) gives the host loop's bits, step by step,
    /// with and without Nesterov, here both run on flex.
    #[test]
    fn the_device_path_is_the_host_loop() {
        let device = Device::flex();
        let shape = [3, 5];
        let values = |t: &Tensor<2>| t.to_data().try_to_vec::<f32>().unwrap();
        let tensor = |k: f32| {
            let x: Vec<f32> = (0..15).map(|i| (i as f32 * 0.7 + k).cos()).collect();
            Tensor::<2>::from_data(TensorData::new(x, shape), &device)
        };
        for nesterov in [false, true] {
            let sgd = FusedSgd {
                momentum: Some(0.9),
                nesterov,
                weight_decay: Some(1e-2),
            };
            let (mut p_host, mut p_device) = (tensor(0.0), tensor(0.0));
            let (mut v_host, mut v_device) = (None, None);
            for k in 1..4 {
                let grad = tensor(k as f32);
                (p_host, v_host) = sgd.step_on_host(0.05, p_host, grad.clone(), v_host);
                (p_device, v_device) = sgd.step_on_device(0.05, p_device, grad, v_device);
                assert_eq!(
                    values(&p_host),
                    values(&p_device),
                    "step {k}, nesterov {nesterov}"
                );
                let (vh, vd) = (v_host.as_ref().unwrap(), v_device.as_ref().unwrap());
                assert_eq!(values(vh), values(vd), "velocity, step {k}");
            }
        }
    }

    /// Without momentum or decay the step is plain `p - lr g`.
    #[test]
    fn plain_sgd_steps_by_the_gradient() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let start = LinearConfig::new(6, 2).init(&device);
        let mut plain = ModuleOptimizer::from(FusedSgd {
            momentum: None,
            nesterov: false,
            weight_decay: None,
        });
        let a = steps(&mut plain, start.clone(), 0, 2, &device);
        let b = steps(&mut SgdConfig::new().init(), start, 0, 2, &device);
        assert_eq!(values(&a), values(&b));
    }
}
