//! The MLPs' tanh as one backend operation with its own backward (burn's backend-extension
//! API): on flex a branch-free f32 kernel the compiler vectorises, saving its output for the
//! backward pass g·(1 − y)(1 + y); on other backends (burn's wgpu device) the backend's own
//! `tanh`.
//!
//! Why: flex computes `exp` and `tanh` by calling libm's scalar routines once per entry, and
//! burn-autodiff's backward of `exp` and `tanh` recomputes the forward from the saved input.
//! Composing tanh from `exp` (the form before this op) cost two scalar `expf` per entry and
//! step plus a clamp whose backward is two masks: over half of a pendulum run's time
//! (docs/perf.md, "The pendulum PPO run's wall time").

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{unary, Backward, Ops, OpsKind};
use burn::backend::flex::ops::{binary::binary_op, unary::unary_op};
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, DType, Dispatch, Flex};
use burn::tensor::Tensor;

/// tanh and its backward as backend operations.
#[backend_extension(Flex, Cube: cfg(feature = "learn-wgpu"), Autodiff)]
pub trait TanhBackend: Backend {
    /// tanh of every entry.
    fn tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::float_tanh(x)
    }

    /// The gradient of the input, given tanh's output `y` and the gradient of the output:
    /// grad · (1 − y)(1 + y).
    fn tanh_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        let one_minus = Self::float_add_scalar(Self::float_neg(y.clone()), 1f32.into());
        let one_plus = Self::float_add_scalar(y, 1f32.into());
        Self::float_mul(grad, Self::float_mul(one_minus, one_plus))
    }
}

impl TanhBackend for Flex {
    fn tanh(mut x: FloatTensor<Self>) -> FloatTensor<Self> {
        // In place where flex's own unary ops would be (an unshared, contiguous f32 tensor),
        // so that the loop can be compiled for AVX2; flex's loop otherwise.
        let layout = x.layout();
        if x.dtype() == DType::F32
            && x.is_unique()
            && layout.is_contiguous()
            && layout.start_offset() == 0
        {
            let n = layout.num_elements();
            tanh_in_place(&mut x.storage_mut::<f32>()[..n]);
            return x;
        }
        unary_op(x, tanh_f32, f64::tanh)
    }

    fn tanh_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        binary_op(
            y,
            grad,
            |y: f32, g| g * ((1.0 - y) * (1.0 + y)),
            |y: f64, g| g * ((1.0 - y) * (1.0 + y)),
            None,
        )
    }
}

#[cfg(feature = "learn-wgpu")]
impl TanhBackend for burn::backend::Cube {}

impl<B: Backend + TanhBackend, C: CheckpointStrategy> TanhBackend for Autodiff<B, C> {
    fn tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        /// Keeps the forward's output: the backward needs only y.
        #[derive(Debug)]
        struct TanhStep;

        impl<B: Backend + TanhBackend> Backward<B, 1> for TanhStep {
            type State = FloatTensor<B>;

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _: &mut Checkpointer,
            ) {
                let y = ops.state;
                unary::<B, _>(ops.parents, ops.node, grads, |grad| {
                    B::tanh_backward(y, grad)
                });
            }
        }

        match TanhStep.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = B::tanh(x.into_primitive());
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::tanh(x.into_primitive())),
        }
    }
    // tanh_backward: the default, composed of differentiable operations (PPO needs no
    // second derivatives).
}

/// tanh of every entry of `x`, differentiable, on any device.
pub fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as TanhBackend>::tanh(x.into_dispatch()))
}

/// [`tanh_f32`] over a slice: with AVX2 where the CPU has it (8 entries per instruction
/// instead of SSE2's 4; no FMA, so the same bits either way).
fn tanh_in_place(v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { tanh_in_place_avx2(v) };
        return;
    }
    v.iter_mut().for_each(|x| *x = tanh_f32(*x));
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn tanh_in_place_avx2(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = tanh_f32(*x));
}

/// From this |x| on, tanh is 1 in f32: 1 − tanh 9.1 ≈ 2.5·10⁻⁸ is less than half the step
/// below 1 (3·10⁻⁸), while tanh 9 still rounds to the f32 below 1.
const SATURATES_AT: f32 = 9.1;

/// tanh in f32 without branches or library calls, so that a loop over it vectorises:
/// tanh a = m/(m + 2) with m = e^{2a} − 1 from [`expm1_f32`] (no cancellation near 0, where
/// 1 − 2/(e^{2a} + 1) would lose the digits), a = |x| capped where tanh is 1, the sign
/// restored with `copysign`, NaN passed through. Within 3 ulp of f64's tanh over ±20,
/// signed zeros kept (tested).
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let m = expm1_f32(2.0 * x.abs().min(SATURATES_AT));
    let t = m / (m + 2.0);
    if x.is_nan() {
        x
    } else {
        t.copysign(x)
    }
}

/// e^y − 1 for 0 ≤ y ≤ 18.2 (what [`tanh_f32`] needs), branch-free: y = n·ln 2 + r with n
/// the nearest integer (the 1.5·2²³ rounding trick) and |r| ≤ ln 2 / 2 (ln 2 in two parts,
/// so that r is exact to f32), e^r − 1 by its Taylor series to r⁸ (the first dropped term is
/// < 2·10⁻⁹ of the sum), then e^y − 1 = 2ⁿ·(e^r − 1) + (2ⁿ − 1) with 2ⁿ put straight into
/// the exponent bits: exact scaling, and 2ⁿ − 1 exact up to n = 24 (e^y ≈ 1.7·10⁷; beyond,
/// tanh is 1 anyway).
#[inline(always)]
fn expm1_f32(y: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5 · 2²³
    const LN2_HI: f32 = 0.693_145_75; // ln 2 to 16 bits, so n·LN2_HI is exact for n < 2⁸
    const LN2_LO: f32 = 1.428_606_8e-6; // ln 2 − LN2_HI
    let shifted = y * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let r = (y - n * LN2_HI) - n * LN2_LO;
    let p = 1.0 / 40320.0;
    let p = p * r + 1.0 / 5040.0;
    let p = p * r + 1.0 / 720.0;
    let p = p * r + 1.0 / 120.0;
    let p = p * r + 1.0 / 24.0;
    let p = p * r + 1.0 / 6.0;
    let p = p * r + 0.5;
    let p = p * r + 1.0;
    let em1_r = p * r;
    let scale = f32::from_bits(n_bits.wrapping_add(127) << 23);
    scale * em1_r + (scale - 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    /// Distance in f32 steps between two finite values of the same sign.
    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    #[test]
    fn tanh_f32_is_within_three_ulp_of_f64() {
        let mut worst = (0u32, 0.0f32);
        // Every 997th f32 in [0, 20] (and its negative).
        let mut xs: Vec<f32> = (0..=20.0f32.to_bits())
            .step_by(997)
            .map(f32::from_bits)
            .collect();
        // Around the first change of n in expm1_f32 (2|x| = ln 2 / 2).
        xs.extend((-2000..=2000).map(|i| 0.173_286_8 + i as f32 * 1e-7));
        for &x in &xs {
            for x in [x, -x] {
                let want = (x as f64).tanh() as f32;
                let got = tanh_f32(x);
                let d = ulps(got, want);
                if d > worst.0 {
                    worst = (d, x);
                }
                assert!(d <= 3, "tanh({x}) = {got}, f64 says {want}: {d} ulp");
            }
        }
        assert!(
            worst.0 >= 1,
            "not one value off by an ulp: the test would not notice"
        );
        for x in [20.0f32, 50.0, 1e30, f32::INFINITY] {
            assert_eq!(tanh_f32(x), 1.0);
            assert_eq!(tanh_f32(-x), -1.0);
        }
        assert!(tanh_f32(f32::NAN).is_nan());
        assert_eq!(tanh_f32(0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(tanh_f32(-0.0).to_bits(), (-0.0f32).to_bits());
        assert_eq!(tanh_f32(1e-30), 1e-30);
    }

    #[test]
    fn expm1_f32_is_within_two_ulp_of_f64_on_its_range() {
        let mut ys: Vec<f32> = (0..=182_000).map(|i| i as f32 * 1e-4).collect();
        ys.extend((1..=1000).map(|i| i as f32 * 1e-9));
        for y in ys {
            let want = (y as f64).exp_m1() as f32;
            let got = expm1_f32(y);
            assert!(ulps(got, want) <= 2, "expm1({y}) = {got}, f64 says {want}");
        }
    }

    /// The op's inputs: ±50 in steps of 0.25 (saturated entries included), and weights
    /// 1, 2, 3, … for a weighted sum, so that a gradient ignoring the incoming one fails.
    fn inputs() -> (Vec<f32>, Vec<f32>) {
        let xs: Vec<f32> = (-200..=200).map(|i| i as f32 * 0.25).collect();
        let w = (0..xs.len()).map(|i| 1.0 + (i % 3) as f32).collect();
        (xs, w)
    }

    /// tanh of `xs` on `dev` (with autodiff) and the gradient of Σ wᵢ·tanh xᵢ.
    fn value_and_gradient(dev: &Device, xs: &[f32], w: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let vec = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), dev);
        let x = vec(xs).require_grad();
        let y = tanh(x.clone());
        let grads = (y.clone() * vec(w)).sum().backward();
        let g = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>();
        (y.into_data().try_to_vec::<f32>().unwrap(), g.unwrap())
    }

    /// The op's value and gradient on flex with autodiff, and without autodiff, against
    /// f64's tanh and 1 − tanh², saturated inputs included (finite gradient 0, not NaN).
    #[test]
    fn tanh_op_value_and_gradient_match_f64() {
        let (xs, w) = inputs();
        let (y, g) = value_and_gradient(&Device::flex().autodiff(), &xs, &w);
        let plain = tanh(Tensor::<1>::from_data(
            TensorData::new(xs.clone(), [xs.len()]),
            &Device::flex(),
        ))
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
        for (i, &x) in xs.iter().enumerate() {
            let t = (x as f64).tanh();
            assert!(
                ulps(y[i], t as f32) <= 3,
                "tanh({x}) = {}, f64 says {t}",
                y[i]
            );
            assert_eq!(y[i], plain[i], "autodiff and plain forward differ at {x}");
            let want = w[i] as f64 * (1.0 - t * t);
            assert!(
                g[i].is_finite() && (g[i] as f64 - want).abs() < 1e-6,
                "tanh'({x})·{} = {}, want {want}",
                w[i],
                g[i]
            );
        }
    }

    /// On burn's wgpu device (the backend's own tanh, the default backward): the same values
    /// and gradients to f32 rounding of a GPU's tanh.
    #[cfg(feature = "learn-wgpu")]
    #[test]
    fn tanh_op_on_the_wgpu_device_matches_f64() {
        use crate::ppo::{train::learn_device, LearnDevice};
        let dev = learn_device(LearnDevice::Wgpu).expect("burn's wgpu device");
        let (xs, w) = inputs();
        let (y, g) = value_and_gradient(&dev, &xs, &w);
        for (i, &x) in xs.iter().enumerate() {
            let t = (x as f64).tanh();
            assert!((y[i] as f64 - t).abs() < 1e-6, "tanh({x}) = {}", y[i]);
            let want = w[i] as f64 * (1.0 - t * t);
            assert!(
                g[i].is_finite() && (g[i] as f64 - want).abs() < 1e-5,
                "tanh'({x})·{} = {}, want {want}",
                w[i],
                g[i]
            );
        }
    }
}
