//! The counter-based RNG, the bit-identical Rust twin of `rng_*` in `shaders/engine/common.wgsl`.
//!
//! A draw is a pure hash of (seed, env index, episode, stream), so it depends neither on the
//! batch size nor on the order in which envs are stepped.

/// The layout of the streams under one key (seed, env, episode): every kind of draw has its
/// own base, written into the shaders as WGSL `const`s by [`crate::gpu::wgsl::runner_consts`]
/// so that the two sides cannot disagree. A stream owns two raw draws (see
/// [`RngKey::uniform`]), so a base may be used up to 2³⁰.
pub mod streams {
    /// `env_reset` and `env_make_params`' own draws (initial state, itch, estimate noise,
    /// desynchronised start): `RESET + k`, k < 1000.
    pub const RESET: u32 = 0;
    /// Per-step noise inside `env_step` (e.g. involuntary motion): `STEP + f(step, j)`.
    pub const STEP: u32 = 1000;
    /// System-parameter draws: `PARAMS + j` for parameter j.
    pub const PARAMS: u32 = 1 << 24;
    /// Sensor noise on the recorded measurements: `SENSOR + step·M + j` for signal j of M.
    pub const SENSOR: u32 = 1 << 25;
    /// Estimators (particle filters, SPM guesses) running beside the envs: `ESTIMATOR + k`.
    pub const ESTIMATOR: u32 = 1 << 26;
    /// Random inputs of host-side drivers (identification's human excitation):
    /// `EXCITATION + f(step, j)`.
    pub const EXCITATION: u32 = 1 << 27;

    /// `(name, value)` of every base, in the order above (the WGSL constants' source).
    pub const ALL: [(&str, u32); 6] = [
        ("STREAM_RESET", RESET),
        ("STREAM_STEP", STEP),
        ("STREAM_PARAMS", PARAMS),
        ("STREAM_SENSOR", SENSOR),
        ("STREAM_ESTIMATOR", ESTIMATOR),
        ("STREAM_EXCITATION", EXCITATION),
    ];
}

/// "lowbias32" integer finaliser; the same constants as `mix32` in the shader.
#[inline]
pub fn mix32(v: u32) -> u32 {
    let mut x = v;
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// Where in the random stream a draw comes from: one key per (seed, env, episode).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RngKey {
    pub seed: u64,
    /// Global env index (independent of chunking and of the batch size).
    pub env: u32,
    /// Episode counter of that env (resets so far).
    pub episode: u32,
}

impl RngKey {
    pub fn new(seed: u64, env: u32, episode: u32) -> Self {
        Self { seed, env, episode }
    }

    /// Raw 32-bit draw number `stream`.
    #[inline]
    pub fn u32(&self, stream: u32) -> u32 {
        let mut h = mix32((self.seed as u32) ^ 0x9e37_79b9);
        h = mix32(h ^ ((self.seed >> 32) as u32) ^ 0x85eb_ca6b);
        h = mix32(h ^ self.env ^ 0xc2b2_ae35);
        h = mix32(h ^ self.episode ^ 0x27d4_eb2f);
        mix32(h ^ stream ^ 0x1656_67b1)
    }

    /// Uniform in [0, 1) from draw `2·stream`, top 24 bits (exact in f32). Streams own two
    /// draws each, so a uniform and a normal of different streams never share one.
    #[inline]
    pub fn uniform(&self, stream: u32) -> f32 {
        (self.u32(2 * stream) >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// An index uniform in 0..n from stream `stream` (n ≥ 1): the start step of a
    /// desynchronised episode.
    #[inline]
    pub fn index(&self, stream: u32, n: u32) -> u32 {
        ((self.uniform(stream) * n as f32) as u32).min(n - 1)
    }

    /// Standard normal by Box–Muller from draws `2·stream` and `2·stream + 1`.
    #[inline]
    pub fn normal(&self, stream: u32) -> f32 {
        let u1 = ((self.u32(2 * stream) >> 8) as f32 + 0.5) * (1.0 / 16_777_216.0);
        let u2 = (self.u32(2 * stream + 1) >> 8) as f32 * (1.0 / 16_777_216.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mix32_is_a_bijection_on_a_sample() {
        // lowbias32 is invertible: distinct inputs never collide.
        let mut seen: Vec<u32> = (0..100_000u32)
            .map(|i| mix32(i.wrapping_mul(2_654_435_761)))
            .collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 100_000);
        assert_eq!(
            mix32(0),
            0,
            "zero is lowbias32's fixed point; keys xor constants to avoid it"
        );
    }

    #[test]
    fn uniform_moments() {
        let n = 200_000;
        let mut sum = 0.0f64;
        let mut sq = 0.0f64;
        for i in 0..n {
            let u = RngKey::new(7, i, 0).uniform(3) as f64;
            assert!((0.0..1.0).contains(&u));
            sum += u;
            sq += u * u;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.002, "var {var}");
    }

    #[test]
    fn normal_moments() {
        let n = 200_000;
        let (mut sum, mut sq) = (0.0f64, 0.0f64);
        for i in 0..n {
            let z = RngKey::new(11, i, 5).normal(1) as f64;
            sum += z;
            sq += z * z;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
    }

    #[test]
    fn every_key_field_changes_the_draw() {
        let base = RngKey::new(1, 2, 3);
        let d = base.u32(4);
        assert_ne!(d, RngKey::new(2, 2, 3).u32(4));
        assert_ne!(d, RngKey::new(1 | (1 << 40), 2, 3).u32(4));
        assert_ne!(d, RngKey::new(1, 3, 3).u32(4));
        assert_ne!(d, RngKey::new(1, 2, 4).u32(4));
        assert_ne!(d, base.u32(5));
    }
}
