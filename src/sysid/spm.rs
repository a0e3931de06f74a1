//! The search-parameter model (SPM; Du et al. 2021, "Auto-tuned sim-to-real transfer"): a
//! burn MLP that, from a window of W consecutive measurement rows of one env (its sensor
//! signals, which hold the state and the applied input: the octorotor's speeds, voltages
//! and currents, the assist arm's angles, velocities, targets, force and commands) and a
//! candidate guess of every parameter, predicts per parameter whether the guess is above
//! the truth. At use the guess moves against the prediction: μ ← μ − α_k·(p̄ − 0.5).
//!
//! - **Input**: the window, each signal normalised by its mean and std over the training
//!   windows; the tremor phase of the window's first row (±1: + on even steps since the
//!   reset; a window alone cannot tell a tremor a from −a); and per parameter a positional
//!   encoding of the guess in range units g̃ = (g − lo)/(hi − lo) (of ln g for a
//!   resistance): sin and cos of 2ᵏ·π·g̃, k < F.
//! - **Network** (the method's public code): 2 × `hidden` (400) ELU units with dropout 0.5
//!   (masks from the counter RNG, so training is reproducible), one logit per parameter for
//!   "guess > truth"; orthogonal init (gain √2, head 1).
//! - **Training**: windows of W = 10 rows (stride 5, so that they start on both tremor
//!   phases; the method used 10) recorded from `train_envs` envs run by
//!   the same driver as the evaluation on another seed, with their true ξ; per sample and
//!   parameter a fresh guess on both sides of the truth (label 1 above, 0 below): half
//!   uniform on the range, half at a log-uniform distance of 0.5–100 % of it, so that calls
//!   close to the truth are learnt too; binary cross-entropy on logits, Adam lr 1e-3,
//!   `steps` minibatches of `batch` (2000 × 256 by default); 10 % of the windows held out
//!   for the reported accuracy.
//! - **Use**: every row a window of the last W rows (stride 1); the predictions in
//!   [0.3, 0.7] count as 0.5, the others are rounded, and the calls of the last W windows
//!   are averaged into p̄; at each update the guess (in range units) moves by α_k·(p̄ − 0.5) with
//!   α_k = α/√(1 + k/10), α = 0.1, k the updates since the reset. The method's constant α
//!   leaves a limit cycle of ±α/2 of the range; the decay lets it settle. The search starts
//!   at the training ξ's mean. Its reported std is the current step α_k in the parameter's
//!   unit (a resolution, not a posterior).

use std::cell::RefCell;
use std::rc::Rc;
use std::time::Instant;

use burn::module::Module;
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::{elu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::engine::rng::{streams, RngKey};
use crate::engine::VecEnv;
use crate::error::{Error, Result};
use crate::ppo::model::linear;
use crate::ppo::rollout::host;
use crate::sysid::{Estimate, Estimator, Method};

/// The SPM's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpmConfig {
    /// Rows per window.
    pub window: usize,
    /// Stride between training windows, rows.
    pub train_stride: usize,
    /// Positional-encoding frequencies.
    pub freqs: usize,
    pub hidden: usize,
    pub dropout: f64,
    pub lr: f64,
    pub batch: usize,
    /// Adam steps.
    pub steps: usize,
    /// Envs whose episodes make the training windows.
    pub train_envs: usize,
    /// Search step, in units of the parameter's range.
    pub alpha: f32,
    /// Predictions inside this band count as 0.5.
    pub dead_zone: [f32; 2],
    pub seed: u64,
}

impl Default for SpmConfig {
    fn default() -> Self {
        Self {
            window: 10,
            train_stride: 5,
            freqs: 10,
            hidden: 400,
            dropout: 0.5,
            lr: 1e-3,
            batch: 256,
            steps: 2000,
            train_envs: 1000,
            alpha: 0.1,
            dead_zone: [0.3, 0.7],
            seed: 0x5b3,
        }
    }
}

impl SpmConfig {
    pub fn validate(&self) -> Result<()> {
        let sizes = [
            ("spm window", self.window),
            ("spm train_stride", self.train_stride),
            ("spm freqs", self.freqs),
            ("spm hidden", self.hidden),
            ("spm batch", self.batch),
            ("spm steps", self.steps),
            ("spm train_envs", self.train_envs),
        ];
        for (name, v) in sizes {
            if v == 0 {
                return Err(Error::config(name, "must be at least 1"));
            }
        }
        if self.freqs > 20 {
            return Err(Error::config(
                "spm freqs",
                format!(
                    "{} frequencies: 2^k·π loses all precision in f32 beyond 20",
                    self.freqs
                ),
            ));
        }
        if !(self.dropout.is_finite() && (0.0..1.0).contains(&self.dropout)) {
            return Err(Error::config(
                "spm dropout",
                format!("{} is not a probability below 1", self.dropout),
            ));
        }
        crate::sysid::check_positive("spm lr", self.lr as f32)?;
        crate::sysid::check_positive("spm alpha", self.alpha)?;
        let [a, b] = self.dead_zone;
        if !((0.0..=0.5).contains(&a) && (0.5..=1.0).contains(&b)) {
            return Err(Error::config(
                "spm dead_zone",
                format!("[{a}, {b}] must lie around 0.5 inside [0, 1]"),
            ));
        }
        Ok(())
    }
}

/// The parameters an SPM searches: names, their indices into ξ and the search ranges,
/// linear or logarithmic (a positive scale parameter such as a resistance is searched in
/// ln: the analogue of the method's step scaled by μ).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Searched {
    pub names: Vec<String>,
    pub index: Vec<usize>,
    pub lo: Vec<f32>,
    pub hi: Vec<f32>,
    pub log: Vec<bool>,
}

impl Searched {
    /// `names` of `env`'s ξ with their ranges (lo, hi, logarithmic).
    pub fn of(env: &dyn VecEnv, names: &[&str], ranges: &[(f32, f32, bool)]) -> Result<Self> {
        let spec = env.spec();
        let mut index = Vec::new();
        for &n in names {
            index.push(
                spec.params
                    .iter()
                    .position(|p| p.name == n)
                    .ok_or_else(|| {
                        Error::config("spm", format!("env {} has no parameter `{n}`", spec.name))
                    })?,
            );
        }
        Ok(Self {
            names: names.iter().map(|s| s.to_string()).collect(),
            index,
            lo: ranges.iter().map(|r| r.0).collect(),
            hi: ranges.iter().map(|r| r.1).collect(),
            log: ranges.iter().map(|r| r.2).collect(),
        })
    }
    fn dim(&self) -> usize {
        self.names.len()
    }
    /// Parameter j's value `v` in range units (0 at lo, 1 at hi).
    pub fn to_unit(&self, j: usize, v: f32) -> f32 {
        if self.log[j] {
            (v.max(1e-12).ln() - self.lo[j].ln()) / (self.hi[j].ln() - self.lo[j].ln())
        } else {
            (v - self.lo[j]) / (self.hi[j] - self.lo[j])
        }
    }
    /// The value at `g` range units.
    pub fn from_unit(&self, j: usize, g: f32) -> f32 {
        if self.log[j] {
            (self.lo[j].ln() + g * (self.hi[j].ln() - self.lo[j].ln())).exp()
        } else {
            self.lo[j] + g * (self.hi[j] - self.lo[j])
        }
    }
    /// d value / d g at `g`.
    fn slope(&self, j: usize, g: f32) -> f32 {
        if self.log[j] {
            self.from_unit(j, g) * (self.hi[j].ln() - self.lo[j].ln())
        } else {
            self.hi[j] - self.lo[j]
        }
    }
}

/// Windows of one env's rows: the last W rows and the rows seen since the reset.
#[derive(Clone, Debug)]
struct Rings {
    w: usize,
    m: usize,
    rows: Vec<f32>,
    seen: Vec<u32>,
}

impl Rings {
    fn new(n: usize, w: usize, m: usize) -> Self {
        Self {
            w,
            m,
            rows: vec![0.0; n * w * m],
            seen: vec![0; n],
        }
    }
    fn push(&mut self, e: usize, row: &[f32]) {
        let slot = self.seen[e] as usize % self.w;
        let at = (e * self.w + slot) * self.m;
        self.rows[at..at + self.m].copy_from_slice(row);
        self.seen[e] += 1;
    }
    /// Whether env e has a full window ending at its latest row, on the stride.
    fn ready(&self, e: usize, stride: usize) -> bool {
        let s = self.seen[e] as usize;
        s >= self.w && (s - self.w).is_multiple_of(stride)
    }
    /// The window of env e, oldest row first, and the phase of its first row.
    fn window(&self, e: usize, out: &mut Vec<f32>) -> f32 {
        let s = self.seen[e] as usize;
        for k in 0..self.w {
            let slot = (s - self.w + k) % self.w;
            let at = (e * self.w + slot) * self.m;
            out.extend_from_slice(&self.rows[at..at + self.m]);
        }
        if (s - self.w).is_multiple_of(2) {
            1.0
        } else {
            -1.0
        }
    }
    fn reset(&mut self, e: usize) {
        self.seen[e] = 0;
    }
}

/// Training windows: `[K, W·M]` rows, their phase and their truth `[K, P]`.
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    pub windows: Vec<f32>,
    pub phase: Vec<f32>,
    pub truth: Vec<f32>,
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.phase.len()
    }
    pub fn is_empty(&self) -> bool {
        self.phase.is_empty()
    }
}

/// An [`Estimator`] that only records training windows (with the env's true ξ) into a
/// shared [`Dataset`]; its estimate is a placeholder of zeros that nothing reads.
pub struct Collector {
    searched: Searched,
    rings: Rings,
    stride: usize,
    pub data: Rc<RefCell<Dataset>>,
}

impl Collector {
    pub fn new(env: &dyn VecEnv, searched: Searched, cfg: &SpmConfig) -> Self {
        Self {
            rings: Rings::new(env.num_envs(), cfg.window, env.spec().measure_dim()),
            searched,
            stride: cfg.train_stride,
            data: Rc::default(),
        }
    }
}

impl Estimator for Collector {
    fn method(&self) -> Method {
        Method::Spm
    }
    fn names(&self) -> Vec<String> {
        self.searched.names.clone()
    }
    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        for &e in envs {
            self.rings.reset(e);
        }
        Ok(())
    }
    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        let m = env.measurements()?;
        let xi = env.xi()?;
        let (n, md, p) = (
            env.num_envs(),
            env.spec().measure_dim(),
            env.spec().num_params(),
        );
        let mut data = self.data.borrow_mut();
        for t in 0..rows {
            for e in 0..n {
                let at = (t * n + e) * md;
                self.rings.push(e, &m[at..at + md]);
                if self.rings.ready(e, self.stride) {
                    let phase = self.rings.window(e, &mut data.windows);
                    data.phase.push(phase);
                    for &j in &self.searched.index {
                        data.truth.push(xi[e * p + j]);
                    }
                }
            }
        }
        Ok(())
    }
    fn estimate(&mut self, _env: &mut dyn VecEnv) -> Result<Estimate> {
        let (n, d) = (self.rings.seen.len(), self.searched.dim());
        Ok(Estimate {
            names: self.names(),
            n,
            mean: vec![0.0; n * d],
            std: vec![0.0; n * d],
        })
    }
}

/// Two ELU layers and a logit head.
#[derive(Module, Debug)]
pub struct SpmNet {
    pub l1: Linear,
    pub l2: Linear,
    pub out: Linear,
}

impl SpmNet {
    fn new(d_in: usize, hidden: usize, d_out: usize, seed: u64, device: &Device) -> Self {
        let key = |l: u32| RngKey::new(seed, 0x5e4, l);
        let g = std::f64::consts::SQRT_2;
        Self {
            l1: linear(d_in, hidden, g, key(0), device),
            l2: linear(hidden, hidden, g, key(1), device),
            out: linear(hidden, d_out, 1.0, key(2), device),
        }
    }

    /// `[B, in] → [B, P]` logits; `masks` are the two hidden layers' dropout masks
    /// (already divided by the keep probability), none at use.
    fn forward(&self, x: Tensor<2>, masks: Option<(Tensor<2>, Tensor<2>)>) -> Tensor<2> {
        let mut h = elu(self.l1.forward(x), 1.0);
        if let Some((m1, _)) = &masks {
            h = h * m1.clone();
        }
        let mut h = elu(self.l2.forward(h), 1.0);
        if let Some((_, m2)) = &masks {
            h = h * m2.clone();
        }
        self.out.forward(h)
    }
}

/// Binary cross-entropy of logits `z` against labels `y`, mean over entries:
/// max(z, 0) − z·y + ln(1 + e^−|z|).
fn bce_logits(z: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    let loss = z.clone().clamp_min(0.0) - z.clone() * y + z.abs().neg().exp().log1p();
    loss.mean()
}

/// How the training went.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SpmTraining {
    pub windows: usize,
    pub steps: usize,
    pub samples: usize,
    /// Mean loss over the last 100 steps.
    pub final_loss: f32,
    /// Share of correct above/below calls on the held-out windows (fresh guesses).
    pub heldout_accuracy: f32,
    /// Of those, only the calls outside the dead zone, and their share of all calls.
    pub heldout_confident_accuracy: f32,
    pub heldout_confident_share: f32,
    pub seconds: f64,
}

/// A trained SPM: the network, the input normalisation and what it searches.
pub struct SpmModel {
    pub cfg: SpmConfig,
    pub searched: Searched,
    /// Per signal: mean and std over the training windows.
    norm_mean: Vec<f32>,
    norm_std: Vec<f32>,
    /// Where a search starts: the training ξ's mean.
    pub start: Vec<f32>,
    net: SpmNet,
    device: Device,
    pub training: SpmTraining,
}

/// Positional encoding of a guess in range units, appended to `out`.
fn encode(g: f32, freqs: usize, out: &mut Vec<f32>) {
    let mut f = std::f32::consts::PI;
    for _ in 0..freqs {
        out.push((f * g).sin());
        out.push((f * g).cos());
        f *= 2.0;
    }
}

impl SpmModel {
    fn inputs(&self) -> usize {
        self.norm_mean.len() * self.cfg.window + 1 + self.searched.dim() * 2 * self.cfg.freqs
    }

    /// One network input row: the normalised window, the phase, the guesses' encodings
    /// (guesses in range units).
    fn input_row(&self, window: &[f32], phase: f32, guesses: &[f32], out: &mut Vec<f32>) {
        let m = self.norm_mean.len();
        for (i, v) in window.iter().enumerate() {
            let j = i % m;
            out.push((v - self.norm_mean[j]) / self.norm_std[j]);
        }
        out.push(phase);
        for &g in guesses {
            encode(g, self.cfg.freqs, out);
        }
    }

    /// Trains an SPM on `data` (windows of `m` signals).
    pub fn train(data: &Dataset, m: usize, searched: Searched, cfg: SpmConfig) -> Result<Self> {
        cfg.validate()?;
        let k = data.len();
        if k < 10 {
            return Err(Error::InvalidSize {
                n: k as u64,
                msg: "the SPM needs at least 10 training windows; run the training episodes longer than one window".into(),
            });
        }
        let started = Instant::now();
        let (w, p) = (cfg.window, searched.dim());
        let mut norm_mean = vec![0.0f64; m];
        let mut norm_sq = vec![0.0f64; m];
        for (i, v) in data.windows.iter().enumerate() {
            norm_mean[i % m] += *v as f64;
            norm_sq[i % m] += (*v as f64).powi(2);
        }
        let count = (k * w) as f64;
        let norm_std: Vec<f32> = (0..m)
            .map(|j| {
                let mu = norm_mean[j] / count;
                ((norm_sq[j] / count - mu * mu).max(0.0).sqrt() as f32).max(1e-6)
            })
            .collect();
        let norm_mean: Vec<f32> = norm_mean.iter().map(|s| (s / count) as f32).collect();
        let start: Vec<f32> = (0..p)
            .map(|j| (0..k).map(|i| data.truth[i * p + j] as f64).sum::<f64>() as f32 / k as f32)
            .collect();
        let device = Device::flex().autodiff();
        let mut model = Self {
            net: SpmNet::new(1, 1, 1, 0, &device),
            cfg: cfg.clone(),
            searched,
            norm_mean,
            norm_std,
            start,
            device: device.clone(),
            training: SpmTraining {
                windows: k,
                steps: cfg.steps,
                samples: cfg.steps * cfg.batch,
                final_loss: f32::NAN,
                heldout_accuracy: f32::NAN,
                heldout_confident_accuracy: f32::NAN,
                heldout_confident_share: f32::NAN,
                seconds: 0.0,
            },
        };
        let d_in = model.inputs();
        model.net = SpmNet::new(d_in, cfg.hidden, p, cfg.seed, &device);
        let held = (k / 10).max(1);
        let train_k = k - held;
        let mut optim = AdamConfig::new().init();
        let bar = crate::app::progress(cfg.steps as u64, "train spm");
        let keep = 1.0 - cfg.dropout;
        let mut recent = Vec::new();
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for step in 0..cfg.steps {
            let key = RngKey::new(cfg.seed, step as u32, 1);
            x.clear();
            y.clear();
            for b in 0..cfg.batch {
                let base = streams::ESTIMATOR + (b * (2 * p + 1)) as u32;
                let i = key.index(base, train_k as u32) as usize;
                let guesses =
                    model.guesses_for(&key, base + 1, &data.truth[i * p..(i + 1) * p], &mut y);
                model.input_row(
                    &data.windows[i * w * m..(i + 1) * w * m],
                    data.phase[i],
                    &guesses,
                    &mut x,
                );
            }
            let mask = |layer: u32| {
                let mk = RngKey::new(cfg.seed, step as u32, 2 + layer);
                let v: Vec<f32> = (0..cfg.batch * cfg.hidden)
                    .map(|i| {
                        if mk.uniform(i as u32) < keep as f32 {
                            (1.0 / keep) as f32
                        } else {
                            0.0
                        }
                    })
                    .collect();
                Tensor::<2>::from_data(TensorData::new(v, [cfg.batch, cfg.hidden]), &device)
            };
            let masks = (cfg.dropout > 0.0).then(|| (mask(0), mask(1)));
            let xt = Tensor::<2>::from_data(TensorData::new(x.clone(), [cfg.batch, d_in]), &device);
            let yt = Tensor::<2>::from_data(TensorData::new(y.clone(), [cfg.batch, p]), &device);
            let loss = bce_logits(model.net.forward(xt, masks), yt);
            let grads = GradientsParams::from_grads(loss.backward(), &model.net);
            model.net = optim.step(cfg.lr, model.net.clone(), grads);
            if step + 100 >= cfg.steps || step % 50 == 0 {
                let l = host(loss.detach())?[0];
                if !l.is_finite() {
                    return Err(Error::Diverged(format!(
                        "the SPM's training loss became {l} at step {step}"
                    )));
                }
                if step + 100 >= cfg.steps {
                    recent.push(l);
                }
                bar.set_message(format!("spm loss {l:.3}"));
            }
            bar.set_position(step as u64 + 1);
        }
        bar.finish_and_clear();
        model.training.final_loss = recent.iter().sum::<f32>() / recent.len().max(1) as f32;
        // Held-out windows with fresh guesses.
        let key = RngKey::new(cfg.seed, u32::MAX, 3);
        let (mut right, mut confident, mut confident_right, mut calls) =
            (0usize, 0usize, 0usize, 0usize);
        for chunk in (train_k..k).collect::<Vec<_>>().chunks(1024) {
            let mut x = Vec::new();
            let mut labels = Vec::new();
            for &i in chunk {
                let g = model.guesses_for(
                    &key,
                    (i * (2 * p + 1)) as u32,
                    &data.truth[i * p..(i + 1) * p],
                    &mut labels,
                );
                model.input_row(
                    &data.windows[i * w * m..(i + 1) * w * m],
                    data.phase[i],
                    &g,
                    &mut x,
                );
            }
            let prob = model.predict(x, chunk.len())?;
            for (q, l) in prob.iter().zip(&labels) {
                calls += 1;
                let call = (*q > 0.5) as u8 as f32;
                right += (call == *l) as usize;
                if *q < cfg.dead_zone[0] || *q > cfg.dead_zone[1] {
                    confident += 1;
                    confident_right += (call == *l) as usize;
                }
            }
        }
        model.training.heldout_accuracy = right as f32 / calls.max(1) as f32;
        model.training.heldout_confident_accuracy =
            confident_right as f32 / confident.max(1) as f32;
        model.training.heldout_confident_share = confident as f32 / calls.max(1) as f32;
        model.training.seconds = started.elapsed().as_secs_f64();
        Ok(model)
    }

    /// Fresh guesses (range units) on both sides of the truth, from `key` at streams
    /// `base..base + 2P`: half uniform on the range, half at a distance log-uniform in
    /// [0.005, 1] of the range on a random side (so that the search's last steps, close to
    /// the truth, are trained too), clamped to the range; their labels (guess above the
    /// truth) are appended to `labels`.
    fn guesses_for(
        &self,
        key: &RngKey,
        base: u32,
        truth: &[f32],
        labels: &mut Vec<f32>,
    ) -> Vec<f32> {
        let s = &self.searched;
        (0..s.dim())
            .map(|j| {
                let u = key.uniform(base + 2 * j as u32);
                let v = key.uniform(base + 2 * j as u32 + 1);
                let t = s.to_unit(j, truth[j]);
                let g = if u < 0.5 {
                    v
                } else {
                    let side = if u < 0.75 { 1.0 } else { -1.0 };
                    (t + side * 10f32.powf(-2.3 * v)).clamp(0.0, 1.0)
                };
                labels.push((s.from_unit(j, g) > truth[j]) as u8 as f32);
                g
            })
            .collect()
    }

    /// P(guess > truth) for `rows` input rows, `[rows, P]`, one batched forward pass.
    fn predict(&self, x: Vec<f32>, rows: usize) -> Result<Vec<f32>> {
        let plain = self.device.clone().without_autodiff();
        let net = self.net.valid();
        let xt = Tensor::<2>::from_data(TensorData::new(x, [rows, self.inputs()]), &plain);
        host(sigmoid(net.forward(xt, None)))
    }
}

/// The search over a batch: per env the current guess (range units), its update count and
/// the calls of its last W windows.
pub struct Spm {
    model: Rc<SpmModel>,
    rings: Rings,
    guess: Vec<f32>,
    updates: Vec<u32>,
    /// `[N, W, P]` calls (0, 0.5, 1) of the last W windows, and windows called per env.
    votes: Vec<f32>,
    voted: Vec<u32>,
}

impl Spm {
    pub fn new(env: &dyn VecEnv, model: Rc<SpmModel>) -> Result<Self> {
        let m = env.spec().measure_dim();
        if m != model.norm_mean.len() {
            return Err(Error::Shape {
                what: "SPM measurement row".into(),
                expected: model.norm_mean.len(),
                got: m,
            });
        }
        let n = env.num_envs();
        let s = &model.searched;
        let start: Vec<f32> = (0..s.dim()).map(|j| s.to_unit(j, model.start[j])).collect();
        Ok(Self {
            rings: Rings::new(n, model.cfg.window, m),
            guess: start.repeat(n),
            updates: vec![0; n],
            votes: vec![0.0; n * model.cfg.window * s.dim()],
            voted: vec![0; n],
            model,
        })
    }

    fn alpha(&self, k: u32) -> f32 {
        self.model.cfg.alpha / (1.0 + k as f32 / 10.0).sqrt()
    }
}

impl Estimator for Spm {
    fn method(&self) -> Method {
        Method::Spm
    }
    fn names(&self) -> Vec<String> {
        self.model.searched.names.clone()
    }
    fn reset(&mut self, envs: &[usize]) -> Result<()> {
        let s = &self.model.searched;
        let p = s.dim();
        crate::sysid::check_envs(envs, self.updates.len())?;
        for &e in envs {
            self.rings.reset(e);
            self.updates[e] = 0;
            self.voted[e] = 0;
            for j in 0..p {
                self.guess[e * p + j] = s.to_unit(j, self.model.start[j]);
            }
        }
        Ok(())
    }

    fn update(&mut self, env: &mut dyn VecEnv, rows: usize) -> Result<()> {
        let m = env.measurements()?;
        let (n, md) = (env.num_envs(), env.spec().measure_dim());
        let p = self.model.searched.dim();
        let mut x = Vec::new();
        let mut owner = Vec::new();
        let mut window = Vec::new();
        for t in 0..rows {
            for e in 0..n {
                let at = (t * n + e) * md;
                self.rings.push(e, &m[at..at + md]);
                if self.rings.ready(e, 1) {
                    window.clear();
                    let phase = self.rings.window(e, &mut window);
                    self.model
                        .input_row(&window, phase, &self.guess[e * p..(e + 1) * p], &mut x);
                    owner.push(e);
                }
            }
        }
        if owner.is_empty() {
            return Ok(());
        }
        let prob = self.model.predict(x, owner.len())?;
        let [lo, hi] = self.model.cfg.dead_zone;
        let w = self.model.cfg.window;
        let mut fresh = vec![false; n];
        for (r, &e) in owner.iter().enumerate() {
            fresh[e] = true;
            let slot = self.voted[e] as usize % w;
            self.voted[e] += 1;
            for j in 0..p {
                let q = prob[r * p + j];
                self.votes[(e * w + slot) * p + j] = if (lo..=hi).contains(&q) {
                    0.5
                } else {
                    q.round()
                };
            }
        }
        for e in 0..n {
            if !fresh[e] {
                continue;
            }
            let a = self.alpha(self.updates[e]);
            let filled = (self.voted[e] as usize).min(w);
            for j in 0..p {
                let pbar = (0..filled)
                    .map(|k| self.votes[(e * w + k) * p + j])
                    .sum::<f32>()
                    / filled as f32;
                let g = &mut self.guess[e * p + j];
                *g = (*g - a * (pbar - 0.5)).clamp(0.0, 1.0);
            }
            self.updates[e] += 1;
        }
        Ok(())
    }

    fn estimate(&mut self, _env: &mut dyn VecEnv) -> Result<Estimate> {
        let s = &self.model.searched;
        let (n, p) = (self.updates.len(), s.dim());
        let mut mean = Vec::with_capacity(n * p);
        let mut std = Vec::with_capacity(n * p);
        for e in 0..n {
            let a = self.alpha(self.updates[e]);
            for j in 0..p {
                let g = self.guess[e * p + j];
                mean.push(s.from_unit(j, g));
                std.push(a * s.slope(j, g));
            }
        }
        Ok(Estimate {
            names: self.names(),
            n,
            mean,
            std,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_is_the_last_rows_oldest_first_with_its_phase() {
        let mut r = Rings::new(2, 3, 2);
        for k in 0..5 {
            r.push(1, &[k as f32, 10.0 + k as f32]);
        }
        assert!(r.ready(1, 1) && !r.ready(0, 1));
        // 5 rows: the window starts at row 2, on a stride of 2, off one of 3.
        assert!(r.ready(1, 2) && !r.ready(1, 3));
        let mut w = Vec::new();
        let phase = r.window(1, &mut w);
        assert_eq!(w, [2.0, 12.0, 3.0, 13.0, 4.0, 14.0]);
        assert_eq!(phase, 1.0, "row 2 is an even step");
        r.push(1, &[5.0, 15.0]);
        w.clear();
        assert_eq!(r.window(1, &mut w), -1.0);
        assert_eq!(w[0], 3.0);
        r.reset(1);
        assert!(!r.ready(1, 1));
    }

    #[test]
    fn the_encoding_tells_nearby_guesses_apart() {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        encode(0.500, 10, &mut a);
        encode(0.502, 10, &mut b);
        assert_eq!(a.len(), 20);
        assert!(a.iter().all(|v| v.abs() <= 1.0));
        let d: f32 = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(d > 0.5, "the highest frequency resolves 0.002: {d}");
        assert!((a[0] - b[0]).abs() < 0.01, "the lowest varies slowly");
    }

    #[test]
    fn bad_settings_are_named() {
        for (cfg, what) in [
            (
                SpmConfig {
                    window: 0,
                    ..SpmConfig::default()
                },
                "spm window",
            ),
            (
                SpmConfig {
                    dropout: 1.0,
                    ..SpmConfig::default()
                },
                "spm dropout",
            ),
            (
                SpmConfig {
                    dead_zone: [0.6, 0.7],
                    ..SpmConfig::default()
                },
                "spm dead_zone",
            ),
            (
                SpmConfig {
                    alpha: f32::NAN,
                    ..SpmConfig::default()
                },
                "spm alpha",
            ),
            (
                SpmConfig {
                    freqs: 30,
                    ..SpmConfig::default()
                },
                "spm freqs",
            ),
        ] {
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains(what), "{what}: {e}");
        }
        let e = SpmModel::train(
            &Dataset::default(),
            3,
            Searched {
                names: vec!["a".into()],
                index: vec![0],
                lo: vec![0.0],
                hi: vec![1.0],
                log: vec![false],
            },
            SpmConfig::default(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("at least 10 training windows"), "{e}");
    }
}
