//! PPO: the loss pieces against hand-computed values, checkpoints (save → load → identical
//! actions; corrupt or missing → a clear error), bit-for-bit resume, the learning thresholds
//! on the pendulum and the octorotor, and the train/eval/plot CLI.

// PPO with burn on the engine's wgpu device (feature `learn-wgpu`).
#[cfg(feature = "learn-wgpu")]
mod shared;

use std::process::Command;
use std::time::Instant;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};
use paramix::envs::octorotor::NOMINAL_GAINS;
use paramix::envs::EnvName;
use paramix::ppo::checkpoint::Checkpoint;
use paramix::ppo::eval::Policy;
use paramix::ppo::model::{gaussian_log_prob, ActorCritic, LOG_SQRT_2PI};
use paramix::ppo::{loss, run, train, PpoConfig};

fn dev() -> Device {
    Device::flex()
}

fn t1(v: &[f32]) -> Tensor<1> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), &dev())
}

fn val(t: Tensor<1>) -> f32 {
    t.into_data().try_into_vec::<f32>().unwrap()[0]
}

#[test]
fn clipped_surrogate_matches_hand_computation() {
    // ratios r = e^{Δ}: Δ = ln 1.5, ln 0.5, ln 1.1, ln 0.9; advantages 1, 1, −2, −1; ε = 0.2.
    // max(−A·r, −A·clip(r)): A=1,r=1.5 → max(−1.5, −1.2) = −1.2; A=1,r=0.5 → max(−0.5, −0.8) = −0.5;
    // A=−2,r=1.1 → max(2.2, 2.2) = 2.2; A=−1,r=0.9 → max(0.9, 0.9) = 0.9. Mean = 0.35.
    let new = t1(&[1.5f32.ln(), 0.5f32.ln(), 1.1f32.ln(), 0.9f32.ln()]);
    let old = t1(&[0.0; 4]);
    let l = val(loss::policy_loss(
        new.clone(),
        old.clone(),
        t1(&[1.0, 1.0, -2.0, -1.0]),
        0.2,
    ));
    assert!((l - 0.35).abs() < 1e-5, "{l}");
    // approx-KL = mean((r − 1) − ln r); clip fraction: |r − 1| > 0.2 for r = 1.5, 0.5 → 0.5.
    let (kl, cf) = loss::diagnostics(new, old, 0.2);
    let want_kl = [1.5f32, 0.5, 1.1, 0.9]
        .iter()
        .map(|r| (r - 1.0) - r.ln())
        .sum::<f32>()
        / 4.0;
    assert!((val(kl) - want_kl).abs() < 1e-6);
    assert!((val(cf) - 0.5).abs() < 1e-6);
}

#[test]
fn clipped_value_loss_matches_hand_computation() {
    // V = 2, V_old = 1, R = 3, ε = 0.2: unclipped (2 − 3)² = 1; clipped V = 1.2 → (1.2 − 3)² = 3.24;
    // max = 3.24. V = 0.5, V_old = 0.4, R = 0: 0.25 vs (0.5 − 0)² = 0.25 → 0.25.
    // ½·mean(3.24, 0.25) = 0.8725; without clipping ½·mean(1, 0.25) = 0.3125.
    let (v, vo, r) = (t1(&[2.0, 0.5]), t1(&[1.0, 0.4]), t1(&[3.0, 0.0]));
    assert!(
        (val(loss::value_loss(
            v.clone(),
            vo.clone(),
            r.clone(),
            0.2,
            true
        )) - 0.8725)
            .abs()
            < 1e-5
    );
    assert!((val(loss::value_loss(v, vo, r, 0.2, false)) - 0.3125).abs() < 1e-6);
}

#[test]
fn gaussian_log_density_entropy_and_advantage_normalisation() {
    // One 2-d action: a = (1, 0), μ = (0, 0), log σ = (0, ln 2):
    // log p = −½·1 − 0 − ln√(2π) + (−½·0 − ln 2 − ln√(2π)) = −0.5 − ln 2 − 2·0.9189385.
    let mean = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0], [1, 2]), &dev());
    let a = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 2]), &dev());
    let lp = val(gaussian_log_prob(mean, t1(&[0.0, 2f32.ln()]), a));
    assert!(
        (lp - (-0.5 - 2f32.ln() - 2.0 * LOG_SQRT_2PI)).abs() < 1e-5,
        "{lp}"
    );
    // Entropy of the policy: Σ (½ + ln√(2π) + log σ).
    let m = ActorCritic::new(3, 2, 8, -0.5, 1, &dev());
    let (_, ent, _) = m.evaluate(Tensor::zeros([4, 3], &dev()), Tensor::zeros([4, 2], &dev()));
    assert!((val(ent) - 2.0 * (0.5 + LOG_SQRT_2PI - 0.5)).abs() < 1e-5);
    // Advantages (1, 2, 3): mean 2, sample std 1 → (−1, 0, 1).
    let n = loss::normalize_advantages(t1(&[1.0, 2.0, 3.0]))
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    assert!(
        n.iter()
            .zip([-1.0, 0.0, 1.0])
            .all(|(a, b)| (a - b).abs() < 1e-5),
        "{n:?}"
    );
}

/// Every parameter's gradient in `g`, in the module's visiting order (None where missing).
struct GradList<'a> {
    g: &'a burn::optim::GradientsParams,
    out: Vec<Option<Vec<f32>>>,
}

impl ModuleVisitor for GradList<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let g = self.g.get::<D>(param.id);
        self.out
            .push(g.map(|t| t.into_data().try_to_vec::<f32>().unwrap()));
    }
}

/// The update back-propagates the actor's and the critic's losses separately (on two
/// threads): every parameter must get the gradient of the summed loss, the critic's too.
#[test]
fn split_actor_and_critic_gradients_equal_those_of_the_summed_loss() {
    use train::{minibatch_gradients, Minibatch};
    let device = Device::flex().autodiff();
    let cfg = PpoConfig {
        ent_coef: 0.01,
        ..PpoConfig::preset(EnvName::Pendulum)
    };
    let model = ActorCritic::new(3, 2, 16, -0.3, 5, &device);
    let b = 48;
    let wave = |k: usize, f: f32| -> Vec<f32> { (0..k).map(|i| (i as f32 * f).sin()).collect() };
    let t2 =
        |v: Vec<f32>, cols: usize| Tensor::<2>::from_data(TensorData::new(v, [b, cols]), &device);
    let t1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [b]), &device);
    let mb = || Minibatch {
        obs: t2(wave(b * 3, 0.37), 3),
        actions: t2(wave(b * 2, 0.71), 2),
        old_logp: t1(wave(b, 0.13).iter().map(|x| x - 2.0).collect()),
        old_values: t1(wave(b, 0.29)),
        advantages: t1(wave(b, 0.53)),
        returns: t1(wave(b, 0.41).iter().map(|x| 2.0 * x).collect()),
    };
    let joint = {
        let m = mb();
        let (logp, entropy, value) = model.evaluate(m.obs, m.actions);
        let adv = loss::normalize_advantages(m.advantages);
        let pg = loss::policy_loss(logp, m.old_logp, adv, cfg.clip_coef);
        let vl = loss::value_loss(
            value,
            m.old_values,
            m.returns,
            cfg.clip_coef,
            cfg.clip_vloss,
        );
        let total = pg + vl.mul_scalar(cfg.vf_coef) - entropy.mul_scalar(cfg.ent_coef);
        burn::optim::GradientsParams::from_grads(total.backward(), &model)
    };
    let list = |g: &burn::optim::GradientsParams| {
        let mut v = GradList { g, out: Vec::new() };
        model.visit(&mut v);
        v.out
    };
    let want = list(&joint);
    assert_eq!(
        want.len(),
        13,
        "3 actor and 3 critic layers (weight, bias) and the log-std"
    );
    for two_threads in [false, true] {
        let (grads, _) = minibatch_gradients(&model, mb(), &cfg, two_threads);
        for (k, (got, want)) in list(&grads).iter().zip(&want).enumerate() {
            let (got, want) = (got.as_ref().unwrap(), want.as_ref().unwrap());
            let worst = got
                .iter()
                .zip(want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst < 1e-6 && want.iter().any(|x| *x != 0.0),
                "parameter {k} (two threads: {two_threads}): off by {worst}"
            );
        }
    }
}

fn tiny(env: &str) -> PpoConfig {
    let name: EnvName = env.parse().unwrap();
    PpoConfig {
        num_envs: 16,
        steps_per_env: 8,
        total_steps: 16 * 8 * 4,
        epochs: 2,
        minibatches: 2,
        checkpoint_every: 2,
        ..PpoConfig::preset(name)
    }
}

#[test]
fn checkpoint_save_load_gives_identical_actions() {
    let dir = tempfile::tempdir().unwrap();
    run::train(tiny("pendulum"), dir.path(), false, None, &mut |_, _| {}).unwrap();
    let ck = Checkpoint::load(dir.path()).unwrap();
    let learner = Checkpoint::load(dir.path())
        .unwrap()
        .into_learner(None)
        .unwrap();
    let spec = learner.spec().clone();
    let obs: Vec<f32> = (0..30).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
    let a = Policy::from_checkpoint(&ck, spec.clone())
        .unwrap()
        .act(&obs)
        .unwrap();
    // A second load of the same file, and a policy built from the continued learner's state.
    let b = Policy::from_checkpoint(&Checkpoint::load(dir.path()).unwrap(), spec)
        .unwrap()
        .act(&obs)
        .unwrap();
    assert_eq!(a, b);
    assert_eq!(a.len(), 10);
    assert!(
        a.iter().any(|x| *x != a[0]),
        "actions depend on the observation: {a:?}"
    );
}

#[test]
fn corrupt_or_missing_checkpoints_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let e = Checkpoint::load(dir.path()).err().unwrap().to_string();
    assert!(
        e.contains("checkpoint") && e.contains("no checkpoint"),
        "{e}"
    );
    run::train(tiny("pendulum"), dir.path(), false, None, &mut |_, _| {}).unwrap();
    let path = dir.path().join("checkpoint.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let e = Checkpoint::load(dir.path()).err().unwrap().to_string();
    assert!(e.contains("corrupted"), "{e}");
    std::fs::write(&path, &bytes[..100]).unwrap();
    assert!(Checkpoint::load(dir.path())
        .err()
        .unwrap()
        .to_string()
        .contains("checkpoint"));
    std::fs::write(&path, b"hello").unwrap();
    let e = Checkpoint::load(dir.path()).err().unwrap().to_string();
    assert!(e.contains("not a paramix checkpoint"), "{e}");
    // A fresh run refuses to overwrite a directory that holds one.
    let e = run::train(tiny("pendulum"), dir.path(), false, None, &mut |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("--resume"), "{e}");
}

/// Every float parameter of a checkpoint's model, in module order.
fn weights(ck: &Checkpoint) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0
                .extend(p.val().into_data().try_into_vec::<f32>().unwrap());
        }
    }
    let m = ck.model_on(&dev(), 3, 1).unwrap();
    let mut c = Collect(Vec::new());
    m.visit(&mut c);
    c.0
}

#[test]
fn resume_continues_bit_for_bit() {
    let (straight, split) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = tiny("pendulum");
    run::train(cfg.clone(), straight.path(), false, None, &mut |_, _| {}).unwrap();
    // Stop after 2 of 4 updates (the checkpoint at update 2), then resume.
    let half = PpoConfig {
        total_steps: cfg.total_steps,
        ..cfg.clone()
    };
    let mut learner = train::Learner::new(half, None).unwrap();
    let start = Instant::now();
    for _ in 0..2 {
        learner.step(start).unwrap();
    }
    Checkpoint::of(&mut learner, 0.0)
        .unwrap()
        .save(&split.path().join("checkpoint.bin"))
        .unwrap();
    drop(learner);
    run::train(cfg, split.path(), true, None, &mut |_, _| {}).unwrap();
    let (a, b) = (
        Checkpoint::load(straight.path()).unwrap(),
        Checkpoint::load(split.path()).unwrap(),
    );
    // The burnpack bytes carry each run's random parameter ids, so compare the values. Equal
    // weights after two more updates also mean the Adam moments were restored.
    assert_eq!(weights(&a), weights(&b), "weights");
    assert_eq!(a.env, b.env, "env batch");
    assert_eq!(a.state.obs_norm, b.state.obs_norm);
    let key = |c: &Checkpoint| {
        c.state
            .history
            .iter()
            .map(|m| {
                (
                    m.update,
                    m.global_step,
                    m.policy_loss,
                    m.value_loss,
                    m.episodic_return.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(key(&a), key(&b), "metrics");
}

#[test]
fn bad_config_values_are_refused_with_the_field_name() {
    let e = train::Learner::new(
        PpoConfig {
            num_envs: 0,
            ..tiny("pendulum")
        },
        None,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("num_envs"), "{e}");
    let e = train::Learner::new(
        PpoConfig {
            lr: -1.0,
            ..tiny("pendulum")
        },
        None,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("lr"), "{e}");
}

/// The learning threshold: `paramix train --env pendulum` with its defaults reaches a
/// mean deterministic return ≥ −250 over 100 episodes within 200 k env steps.
#[test]
fn pendulum_learns_to_minus_250_within_200k_steps() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = PpoConfig::preset(EnvName::Pendulum);
    assert!(cfg.num_updates() as u64 * cfg.batch_size() as u64 <= 200_000);
    let s = run::train(cfg, dir.path(), false, None, &mut |_, _| {}).unwrap();
    let (_, summary) =
        paramix::ppo::evaluate(&Checkpoint::load(dir.path()).unwrap(), 100, 1_000_003, None)
            .unwrap();
    eprintln!(
        "pendulum: {} steps in {:.2} s ({:.0} steps/s); eval {:.1} ± {:.1}",
        s.global_step, s.seconds, s.env_steps_per_s, summary.mean_return, summary.std_return
    );
    assert!(
        summary.mean_return >= -250.0,
        "mean return {:.1} over 100 episodes",
        summary.mean_return
    );
}

/// The gain agent under a motor-3 fault (1.7 Ω) tracks better than the nominal gains.
#[test]
fn octorotor_agent_beats_the_nominal_gains() {
    // The preset flies on the WGSL runner.
    let _ = crate::gpu_or_skip!();
    let dir = tempfile::tempdir().unwrap();
    let cfg = PpoConfig::preset(EnvName::Octorotor);
    run::train(cfg.clone(), dir.path(), false, None, &mut |_, _| {}).unwrap();
    let ck = Checkpoint::load(dir.path()).unwrap();
    let (_, trained) = paramix::ppo::evaluate(&ck, 100, 1_000_003, None).unwrap();
    let nominal =
        paramix::ppo::eval::evaluate_fixed(&cfg, &NOMINAL_GAINS, 100, 1_000_003, None).unwrap();
    eprintln!(
        "octorotor: trained {:.4} m vs nominal {:.4} m",
        trained.mean_metric, nominal.mean_metric
    );
    assert!(
        trained.mean_metric < nominal.mean_metric,
        "trained {} vs nominal {}",
        trained.mean_metric,
        nominal.mean_metric
    );
}

#[test]
fn cli_train_eval_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let bin = crate::common::bin();
    let cfg = dir.path().join("ppo.toml");
    std::fs::write(&cfg, "steps_per_env = 8\nepochs = 2\n").unwrap();
    let st = Command::new(&bin)
        .args([
            "train", "--env", "pendulum", "--envs", "16", "--steps", "1024", "--json", "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    for f in ["config.json", "metrics.csv", "checkpoint.bin"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let header = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    for key in [
        "charts/episodic_return",
        "losses/policy_loss",
        "losses/value_loss",
        "losses/entropy",
        "losses/approx_kl",
        "losses/clipfrac",
        "losses/explained_variance",
        "charts/SPS",
    ] {
        assert!(header.lines().next().unwrap().contains(key), "{key}");
    }
    let ev = Command::new(&bin)
        .args(["eval", "--episodes", "5", "--json", "--policy"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        ev.status.success(),
        "{}",
        String::from_utf8_lossy(&ev.stderr)
    );
    let line = String::from_utf8(ev.stdout).unwrap();
    assert_eq!(line.lines().count(), 1, "{line}");
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(v["episodes"], 5);
    assert!(v["mean_return"].is_f64() && v["std_return"].is_f64());
    assert!(out.join("eval_episodes.csv").exists() && out.join("eval_summary.json").exists());
    let pl = Command::new(&bin).arg("plot").arg(&out).output().unwrap();
    assert!(
        pl.status.success(),
        "{}",
        String::from_utf8_lossy(&pl.stderr)
    );
    assert!(out.join("learning_curve.png").exists() && out.join("learning_curve.svg").exists());
    // Env steps on a log axis beside wall time (metrics.csv has `time_s`).
    let svg = std::fs::read_to_string(out.join("learning_curve.svg")).unwrap();
    assert!(
        svg.contains("env steps (log scale)") && svg.contains("wall time (s)"),
        "{svg}"
    );
    let bad = Command::new(&bin)
        .args(["eval", "--policy"])
        .arg(dir.path().join("nowhere"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no checkpoint"));
    // --env-config: the same policy on a heavier pendulum (a different return), and a
    // config of another env refused with both names.
    let heavy = dir.path().join("heavy.toml");
    std::fs::write(
        &heavy,
        "name = \"pendulum\"\n[params.params]\nmass = { kind = \"fixed\", value = 3.0 }\n",
    )
    .unwrap();
    let ev = Command::new(&bin)
        .args(["eval", "--episodes", "5", "--json", "--env-config"])
        .arg(&heavy)
        .arg("--policy")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        ev.status.success(),
        "{}",
        String::from_utf8_lossy(&ev.stderr)
    );
    let w: serde_json::Value =
        serde_json::from_str(String::from_utf8(ev.stdout).unwrap().trim()).unwrap();
    assert_ne!(w["mean_return"], v["mean_return"]);
    let octo = dir.path().join("octo.toml");
    std::fs::write(&octo, "name = \"octorotor\"\n").unwrap();
    let ev = Command::new(&bin)
        .args(["eval", "--env-config"])
        .arg(&octo)
        .arg("--policy")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&ev.stderr);
    assert!(
        !ev.status.success() && err.contains("pendulum") && err.contains("octorotor"),
        "{err}"
    );
}

#[test]
fn global_norm_clipping_is_the_same_read_at_once_or_kept_on_the_device() {
    use burn::optim::GradientsParams;
    let device = Device::flex().autodiff();
    let model = ActorCritic::new(3, 1, 16, 0.0, 7, &device);
    let obs = Tensor::<2>::from_data(
        TensorData::new(
            (0..24).map(|i| (i as f32 * 0.7).sin() * 4.0).collect(),
            [8, 3],
        ),
        &device,
    );
    let grads = || {
        let loss = model.value(obs.clone()).square().mean().mul_scalar(100.0)
            + model.mean(obs.clone()).sum();
        GradientsParams::from_grads(loss.backward(), &model)
    };
    let flat = |g: &GradientsParams| {
        struct Collect<'a>(&'a GradientsParams, Vec<f32>);
        impl ModuleVisitor for Collect<'_> {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                if let Some(t) = self.0.get::<D>(p.id) {
                    self.1.extend(t.into_data().try_into_vec::<f32>().unwrap());
                }
            }
        }
        let mut c = Collect(g, Vec::new());
        model.visit(&mut c);
        c.1
    };
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let raw = flat(&grads());
    assert!(
        norm(&raw) > 1.0,
        "the example must need clipping: {}",
        norm(&raw)
    );
    for max in [0.5f32, 1e6] {
        let (a, na) = train::clip_global_norm(grads(), &model, max, false).unwrap();
        let (b, nb) = train::clip_global_norm(grads(), &model, max, true).unwrap();
        let (a, b) = (flat(&a), flat(&b));
        assert_eq!(a, b, "max norm {max}");
        let (na, nb) = (val(na), val(nb));
        assert_eq!(na, nb);
        assert!((nb - norm(&raw)).abs() < 1e-3 * norm(&raw));
        let want = norm(&raw).min(max);
        assert!(
            (norm(&b) - want).abs() < 1e-4 * want,
            "{} vs {want}",
            norm(&b)
        );
    }
}

/// The assist preset learns to scratch: 0.4 M of its 3 M steps (at its full learning
/// rate, as they are within the full run) lift the deterministic policy's return well above
/// that of holding the arm still (all-zero actions).
#[test]
fn assist_preset_learns_beyond_holding_still() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = PpoConfig {
        total_steps: 400_000,
        anneal_lr: false,
        ..PpoConfig::preset(EnvName::Assist)
    };
    run::train(cfg.clone(), dir.path(), false, None, &mut |_, _| {}).unwrap();
    let ck = Checkpoint::load(dir.path()).unwrap();
    let (_, trained) = paramix::ppo::evaluate(&ck, 100, 1_000_003, None).unwrap();
    let still = paramix::ppo::eval::evaluate_fixed(&cfg, &[0.0; 4], 100, 1_000_003, None).unwrap();
    eprintln!(
        "assist: trained return {:.1} (scratch metric {:.4}) vs still {:.1} ({:.4})",
        trained.mean_return, trained.mean_metric, still.mean_return, still.mean_metric
    );
    assert!(
        trained.mean_return > still.mean_return + 150.0 && trained.mean_metric > still.mean_metric,
        "trained {} vs still {}",
        trained.mean_return,
        still.mean_return
    );
}

/// A policy trained on motor 3 at 8× is evaluated on 8× by default (its saved config holds
/// the whole env), and on another fault only when asked (`override_env`, the CLI's
/// `--env-config`).
#[test]
fn eval_rebuilds_the_env_the_policy_was_trained_on() {
    use paramix::envs::octorotor::{Decision, OctoConfig};
    use paramix::EnvConfig;
    // The preset flies on the WGSL runner.
    let _ = crate::gpu_or_skip!();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = PpoConfig::preset(EnvName::Octorotor);
    let eight = OctoConfig {
        decision: Decision::Episode,
        ..OctoConfig::default()
    }
    .with_fault(3, 8.0)
    .unwrap();
    cfg.env = EnvConfig::Octorotor(eight.clone());
    cfg.num_envs = 16;
    cfg.total_steps = 16;
    run::train(cfg.clone(), dir.path(), false, None, &mut |_, _| {}).unwrap();
    let ck = Checkpoint::load(dir.path()).unwrap();
    assert_eq!(ck.state.config.env, EnvConfig::Octorotor(eight));
    let mut env = train::make_env(&ck.state.config, 4, false, None).unwrap();
    env.reset(1).unwrap();
    let p = env.spec().num_params();
    assert!(env.xi().unwrap().chunks(p).all(|r| r[2] == 8.0));
    let (_, on_eight) = paramix::ppo::evaluate(&ck, 8, 1_000_003, None).unwrap();
    let fixed_eight =
        paramix::ppo::eval::evaluate_fixed(&cfg, &NOMINAL_GAINS, 8, 1_000_003, None).unwrap();
    // Override: the same policy on the healthy vehicle tracks far better.
    let mut healthy = Checkpoint::load(dir.path()).unwrap();
    let none = EnvConfig::Octorotor(OctoConfig {
        decision: Decision::Episode,
        ..OctoConfig::default()
    });
    paramix::ppo::eval::override_env(&mut healthy, none).unwrap();
    let (_, on_none) = paramix::ppo::evaluate(&healthy, 8, 1_000_003, None).unwrap();
    eprintln!(
        "policy at 8×: {:.3} m, at 1×: {:.3} m (nominal gains at 8×: {:.3} m)",
        on_eight.mean_metric, on_none.mean_metric, fixed_eight.mean_metric
    );
    assert!(on_none.mean_metric < on_eight.mean_metric - 0.2);
    let mut other = Checkpoint::load(dir.path()).unwrap();
    let e = paramix::ppo::eval::override_env(&mut other, EnvConfig::default_for(EnvName::Pendulum))
        .unwrap_err()
        .to_string();
    assert!(e.contains("octorotor") && e.contains("pendulum"), "{e}");
}

/// A `paramix train` killed with SIGKILL at a moment drawn from a fixed seed leaves a
/// consistent directory (a checkpoint that loads, metrics.csv never ahead of it), and
/// `--resume` ends at the uninterrupted run's weights and metrics. Four kill moments: one
/// early by the clock (it may land before the first checkpoint), then one in each later
/// quarter of the run, placed by the run's own checkpointed progress so that a loaded
/// machine cannot move them all past the end or before the start.
#[test]
fn a_run_killed_at_any_moment_resumes_to_the_uninterrupted_result() {
    let root = tempfile::tempdir().unwrap();
    let cfg = root.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "num_envs = 16\nsteps_per_env = 8\ntotal_steps = 30720\nepochs = 2\nminibatches = 2\ncheckpoint_every = 3\n",
    )
    .unwrap();
    let train = |out: &std::path::Path| {
        let mut c = Command::new(crate::common::bin());
        c.args(["train", "--env", "pendulum", "--seed", "7", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(out)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        c
    };
    let straight = root.path().join("straight");
    let t0 = Instant::now();
    assert!(train(&straight).status().unwrap().success());
    let full = t0.elapsed().as_secs_f64();
    let want = Checkpoint::load(&straight).unwrap();
    let history = |c: &Checkpoint| {
        c.state
            .history
            .iter()
            .map(|m| (m.update, m.global_step, m.policy_loss.to_bits()))
            .collect::<Vec<_>>()
    };
    let updates = want.state.history.len();
    let mut lcg = 0x9e37_79b9_u64;
    let mut draw = || {
        lcg = lcg
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (lcg >> 11) as f64 / (1u64 << 53) as f64
    };
    // Kills that hit a running process which had checkpointed already.
    let mut mid_run = 0;
    for k in 0..4 {
        let dir = root.path().join(format!("killed{k}"));
        let mut child = train(&dir).spawn().unwrap();
        if k == 0 {
            // Early, by the clock: may land before the run has written anything.
            std::thread::sleep(std::time::Duration::from_secs_f64(draw() * full / 8.0));
        } else {
            // Quarter k of the run, by its own progress rather than the clock (the clock
            // read under a loaded machine says little about a child's pace): wait until
            // the checkpoint holds a drawn update of that quarter, then up to one
            // checkpoint interval more, so the kill lands anywhere between checkpoints.
            let target = ((k as f64 + draw()) / 4.0 * updates as f64) as usize;
            let target = target.clamp(1, updates.saturating_sub(12));
            let past = |d: &std::path::Path| {
                Checkpoint::load(d).is_ok_and(|c| c.state.history.len() >= target)
            };
            while child.try_wait().unwrap().is_none() && !past(&dir) {
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
            let between = draw() * full * 3.0 / updates as f64;
            std::thread::sleep(std::time::Duration::from_secs_f64(between));
        }
        let running = child.try_wait().unwrap().is_none();
        mid_run += (running && dir.join("checkpoint.bin").exists()) as usize;
        let _ = child.kill();
        child.wait().unwrap();
        if dir.join("checkpoint.bin").exists() {
            let ck = Checkpoint::load(&dir).unwrap();
            let rows = std::fs::read_to_string(dir.join("metrics.csv"))
                .map(|s| s.lines().count().saturating_sub(1))
                .unwrap_or(0);
            assert!(
                rows <= ck.state.history.len(),
                "kill {k}: metrics.csv has {rows} rows, the checkpoint {}",
                ck.state.history.len()
            );
        }
        let status = if dir.join("config.json").exists() {
            let mut c = Command::new(crate::common::bin());
            c.arg("train").arg("--resume").arg(&dir);
            c.stdout(std::process::Stdio::null()).status().unwrap()
        } else {
            // Killed before the run wrote anything of itself: start it again.
            train(&dir).status().unwrap()
        };
        assert!(status.success(), "kill {k}");
        let got = Checkpoint::load(&dir).unwrap();
        assert_eq!(weights(&got), weights(&want), "kill {k}: weights");
        assert_eq!(history(&got), history(&want), "kill {k}: metrics");
    }
    assert!(
        mid_run >= 2,
        "only {mid_run} of 3 progress-timed kills hit a checkpointed, running run ({full:.2} s)"
    );
}

/// Issue 13: the train progress bar showed "6/5". What it shows is the callback's
/// (`m.update`, total): the updates done never exceed the total and end on it, also when
/// the step budget is not a multiple of the batch.
#[test]
fn the_progress_a_run_reports_never_passes_its_total() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = PpoConfig {
        total_steps: 16 * 8 * 4 + 5,
        ..tiny("pendulum")
    };
    let mut seen = Vec::new();
    run::train(cfg, dir.path(), false, None, &mut |m, total| {
        seen.push((m.update, total))
    })
    .unwrap();
    assert!(seen.iter().all(|(done, total)| done <= total), "{seen:?}");
    assert_eq!(seen.first().unwrap().0, 1, "{seen:?}");
    let (done, total) = *seen.last().unwrap();
    assert_eq!((done, total), (5, 5), "{seen:?}");
}

/// Issue 13: after `--resume` the reported env-steps/s counts this process's steps only
/// (not the whole run's over this process's time).
#[test]
fn a_resumed_run_reports_the_speed_of_its_own_steps() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny("pendulum");
    let mut learner = train::Learner::new(cfg.clone(), None).unwrap();
    let start = Instant::now();
    for _ in 0..2 {
        learner.step(start).unwrap();
    }
    let half = learner.global_step;
    Checkpoint::of(&mut learner, 0.0)
        .unwrap()
        .save(&dir.path().join("checkpoint.bin"))
        .unwrap();
    drop(learner);
    let s = run::train(cfg, dir.path(), true, None, &mut |_, _| {}).unwrap();
    let counted = s.env_steps_per_s * s.seconds;
    let new = (s.global_step - half) as f64;
    assert!(
        half > 0 && (counted - new).abs() < 1e-6 * new,
        "{counted} vs {new}"
    );
}
