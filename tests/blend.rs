//! Policy blending (feature `learn`): the mixer's batch against the sub-policies it blends,
//! snapshots of the blend batch, mismatched sub-policy checkpoints, and the study end to end
//! at a tiny size (reruns train nothing again).

use std::path::PathBuf;

use paramix::blend::{BlendEnv, PolicyBank};
use paramix::engine::{Backend, RunnerOptions, VecEnv};
use paramix::envs::assist::Impairment;
use paramix::envs::{EnvConfig, EnvName};
use paramix::experiments::blend::{self, BlendOptions};
use paramix::ppo::eval::Policy;
use paramix::ppo::{run, Checkpoint, PpoConfig};
use paramix::sysid::assist::model::NAMES;
use paramix::sysid::oracle::Oracle;

/// Two tiny co-optimisation sub-policies trained into `dir` (2 PPO updates each).
fn two_subs(dir: &std::path::Path) -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    for (i, imp) in [Impairment::Weakness, Impairment::Tremor]
        .into_iter()
        .enumerate()
    {
        let mut c = PpoConfig::preset(EnvName::Assist);
        c.env = EnvConfig::Assist(blend::env_config(
            paramix::envs::assist::Mode::CoOptimisation,
            imp,
        ));
        c.num_envs = 8;
        c.total_steps = 2 * 8 * 32;
        c.seed = 3 + i as u64;
        let d = dir.join(imp.as_str());
        run::train(c, &d, false, None, &mut |_, _| {}).unwrap();
        out.push((imp.as_str().to_string(), d));
    }
    out
}

fn inner(n: usize) -> Box<dyn VecEnv> {
    let cfg = blend::env_config(
        paramix::envs::assist::Mode::CoOptimisation,
        Impairment::General,
    );
    EnvConfig::Assist(cfg)
        .make(n, &Backend::Cpu, RunnerOptions::default())
        .unwrap()
}

fn blend_env(subs: &[(String, PathBuf)], n: usize) -> BlendEnv {
    let env = inner(n);
    let bank = PolicyBank::load(subs, env.spec()).unwrap();
    let est = Box::new(Oracle::new(env.as_ref(), &NAMES, 0.0, 0, 0).unwrap());
    BlendEnv::new(env, bank, est).unwrap()
}

#[test]
fn a_one_hot_mixer_flies_exactly_its_sub_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let subs = two_subs(tmp.path());
    let n = 6;
    let mut b = blend_env(&subs, n);
    assert_eq!(b.spec().obs_dim(), 5);
    assert_eq!(b.spec().action_dim(), 2);
    // w = N·e₁: the blend is sub-policy 1 (tremor) alone, a = (1/2)·2·π₁(s).
    let ck = Checkpoint::load(&subs[1].1).unwrap();
    let spec = ck.state.config.env.spec().unwrap();
    let alone = Policy::from_checkpoint(&ck, spec).unwrap();
    let mut env = inner(n);
    let mut obs = env.reset(11).unwrap();
    let xi0 = b.reset(11).unwrap();
    // The mixer sees the true ξ of each env.
    assert_eq!(xi0, env.xi().unwrap());
    let w = [0.0f32, 2.0].repeat(n);
    let mut moved = 0.0f32;
    for _ in 0..40 {
        let want = env.step(&alone.act(&obs).unwrap()).unwrap();
        let got = b.step(&w).unwrap();
        for (a, c) in want.reward.iter().zip(&got.reward) {
            assert!(
                (a - c).abs() <= 1e-4 * a.abs().max(1.0),
                "reward {a} vs {c}"
            );
        }
        moved += want.reward.iter().map(|r| r.abs()).sum::<f32>();
        obs = want.obs;
    }
    assert!(moved > 0.0);
    // And the other one-hot blend is another policy: the rewards differ.
    let mut b0 = blend_env(&subs, n);
    b0.reset(11).unwrap();
    let mut b1 = blend_env(&subs, n);
    b1.reset(11).unwrap();
    let mut differ = false;
    for _ in 0..40 {
        let r0 = b0.step(&[2.0f32, 0.0].repeat(n)).unwrap().reward;
        let r1 = b1.step(&w).unwrap().reward;
        differ |= r0.iter().zip(&r1).any(|(a, c)| (a - c).abs() > 1e-3);
    }
    assert!(differ, "the two sub-policies fly alike");
}

#[test]
fn a_blend_batch_snapshot_resumes_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let subs = two_subs(tmp.path());
    let n = 4;
    let w: Vec<f32> = (0..n * 2).map(|i| 0.3 + 0.4 * (i % 3) as f32).collect();
    let mut a = blend_env(&subs, n);
    a.reset(5).unwrap();
    for _ in 0..17 {
        a.step(&w).unwrap();
    }
    let snap = a.snapshot().unwrap();
    let first: Vec<Vec<f32>> = (0..30).map(|_| a.step(&w).unwrap().reward).collect();
    let mut b = blend_env(&subs, n);
    b.reset(99).unwrap();
    b.restore(&snap).unwrap();
    let again: Vec<Vec<f32>> = (0..30).map(|_| b.step(&w).unwrap().reward).collect();
    assert_eq!(first, again);
    assert!(b.restore(&snap[..snap.len() - 4]).is_err());
}

#[test]
fn a_mismatched_sub_policy_checkpoint_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    // A pendulum policy where an assist sub-policy belongs.
    let mut c = PpoConfig::preset(EnvName::Pendulum);
    c.num_envs = 8;
    c.total_steps = 8 * 16;
    let pend = tmp.path().join("pendulum_run");
    run::train(c, &pend, false, None, &mut |_, _| {}).unwrap();
    let env = inner(1);
    let err = PolicyBank::load(&[("weakness".into(), pend.clone())], env.spec())
        .err()
        .expect("a pendulum policy in an assist bank")
        .to_string();
    assert!(
        err.contains("pendulum_run") && err.contains("pendulum"),
        "{err}"
    );
    // A robot-only sub-policy (4 actions) in a co-optimisation bank (7).
    let mut c = PpoConfig::preset(EnvName::Assist);
    c.num_envs = 8;
    c.total_steps = 8 * 32;
    let robot = tmp.path().join("robot_only_run");
    run::train(c, &robot, false, None, &mut |_, _| {}).unwrap();
    let err = PolicyBank::load(&[("limits".into(), robot)], env.spec())
        .err()
        .expect("a robot-only policy in a co-optimisation bank")
        .to_string();
    assert!(
        err.contains("robot_only_run") && err.contains("actions"),
        "{err}"
    );
    // A missing one.
    let err = PolicyBank::load(&[("tremor".into(), tmp.path().join("nowhere"))], env.spec())
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("nowhere"), "{err}");
}

#[test]
fn the_blend_study_runs_end_to_end_and_a_rerun_trains_nothing() {
    use paramix::blend::MixerKind;
    use paramix::experiments::blend::MixerTrain;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("blend");
    let opts = BlendOptions::tiny();
    assert_eq!(opts.mixers, MixerKind::ALL.to_vec());
    assert_eq!((opts.seeds, opts.mixer_train.len()), (2, 2));
    let r = blend::run_blend(&Backend::Cpu, &opts, &dir, &|_, _, _| {}).unwrap();
    // Co-optimisation, per training distribution: 4 sources × 4 mixers, the ξ̂-conditioned
    // policy fed by the 4 sources, 2 DR; beside them 3 sub-policies, the oracle selector,
    // scripted. Robot-only (quick: the first mixer): 2 sources × 1 mixer, 2 ξ̂-conditioned,
    // 2 DR; 3 + 1 + 1. Four conditions each.
    let count = |s: &str| r.summary.iter().filter(|x| x.setting == s).count();
    assert_eq!(count("co_optimisation"), 4 * (2 * (16 + 4 + 2) + 5));
    assert_eq!(count("robot_only"), 4 * (2 * (2 + 2 + 2) + 5));
    for row in &r.summary {
        assert_eq!(row.episodes, opts.episodes);
        assert!(row.mean_scratches >= 0.0 && row.std_scratches >= 0.0);
        assert!((0.0..=1.0).contains(&row.success_rate));
        assert!(row.mean_return.is_finite());
        assert!(
            row.ci_low <= row.mean_scratches + 1e-9 && row.mean_scratches <= row.ci_high + 1e-9,
            "{row:?}"
        );
        assert!(row.ci_low >= 0.0, "a count's interval below 0: {row:?}");
        if row.method == "scripted" {
            assert_eq!((row.env_steps, row.seeds), (0, 1));
        } else {
            assert!(row.env_steps > 0 && row.train_seconds > 0.0, "{row:?}");
            assert_eq!(row.seeds, opts.seeds, "{row:?}");
            assert_eq!(row.seed_means.len(), opts.seeds);
        }
        if let Some(m) = row.mixer {
            assert!(row.method.starts_with("blend_") && row.method.ends_with(m.as_str()));
            assert!(row.mixer_train.is_some());
        }
        let trained_on_dist = row.method.starts_with("blend_")
            || row.method.starts_with("xi_conditioned_")
            || row.method.starts_with("domain_randomization");
        assert_eq!(row.mixer_train.is_some(), trained_on_dist, "{row:?}");
    }
    // The blend's budget is the sub-policies' and the mixer's; DR's and the ξ̂-conditioned
    // policy's equal it, on either training distribution.
    for dist in MixerTrain::ALL {
        let g = |m: &str| {
            r.summary
                .iter()
                .find(|x| {
                    x.setting == "co_optimisation"
                        && x.condition == "general"
                        && x.method == m
                        && x.mixer_train.is_none_or(|d| d == dist)
                })
                .unwrap_or_else(|| panic!("no {m} on {dist}"))
                .env_steps
        };
        for m in MixerKind::ALL {
            assert_eq!(g(&format!("blend_true_{m}")), g("domain_randomization"));
        }
        assert_eq!(g("xi_conditioned_true"), g("domain_randomization"));
        assert_eq!(
            g("blend_true_linear"),
            3 * g("sub_weakness") + g("domain_randomization_mixer_budget")
        );
        assert_eq!(g("oracle_selector"), 3 * g("sub_weakness"));
    }
    // The oracle selector is the condition's own sub-policy, seed by seed.
    let (episodes, _) = blend::load(&dir).unwrap();
    let ep = |m: &str, c: &str| -> Vec<(usize, f64)> {
        episodes
            .iter()
            .filter(|e| e.setting == "co_optimisation" && e.method == m && e.condition == c)
            .map(|e| (e.train_seed, e.scratches))
            .collect()
    };
    assert_eq!(ep("oracle_selector", "tremor"), ep("sub_tremor", "tremor"));
    assert_eq!(ep("oracle_selector", "limits"), ep("sub_limits", "limits"));
    for f in [
        "summary.json",
        "summary.csv",
        "verdicts.json",
        "episodes.csv",
        "results.json",
        "report.md",
        "figures/scratches_co_optimisation_general.png",
        "figures/scratches_co_optimisation_mixture_tremor.svg",
        "figures/sample_efficiency_co_optimisation.svg",
        "figures/sample_efficiency_co_optimisation_mixture.png",
        "figures/mixer_weights_co_optimisation_linear.png",
        "figures/mixer_weights_co_optimisation_mixture_product.svg",
        "figures/mixer_weights_time_co_optimisation_gated.png",
        "figures/mixer_weights_time_co_optimisation_mixture_product.png",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    // Every kept episode is in the CSV: each row's seeds × episodes.
    let csv = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    let rows: usize = r.summary.iter().map(|s| s.seeds * s.episodes).sum();
    assert_eq!(csv.lines().count(), 1 + rows);
    // summary.json keeps the old fields and adds the new ones.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let first = &json.as_array().unwrap()[0];
    for key in [
        "setting",
        "condition",
        "method",
        "mean_scratches",
        "std_scratches",
        "success_rate",
        "mean_return",
        "episodes",
        "env_steps",
        "train_seconds",
        "mixer",
        "seeds",
        "ci_low",
        "ci_high",
    ] {
        assert!(
            first.get(key).is_some(),
            "summary.json lacks `{key}`: {first}"
        );
    }
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains("blend_ukf_gated") && report.contains("oracle_selector"),
        "{report}"
    );
    assert!(
        report.contains("Comparisons") && report.contains("95 %"),
        "{report}"
    );
    // The weights: every mixer on every distribution along three ξ axes; the gated and
    // product mixers' weights in time.
    let (_, saved) = blend::load(&dir).unwrap();
    assert_eq!(
        saved
            .weights
            .iter()
            .filter(|w| w.setting == "co_optimisation")
            .count(),
        3 * 4 * 2
    );
    for w in &saved.weights {
        for (_, ys) in &w.weights {
            assert_eq!(ys.len(), w.values.len());
            if w.mixer.is_some_and(|m| m != MixerKind::Linear) {
                assert!(ys.iter().all(|y| (0.0..=1.0).contains(y)), "{w:?}");
            }
        }
    }
    assert!(saved
        .weight_traces
        .iter()
        .any(|t| t.mixer == MixerKind::Gated && t.t.len() == 200));
    // A rerun with another noise level trains nothing again: every checkpoint is untouched.
    let stamps = |d: &std::path::Path| -> Vec<(PathBuf, std::time::SystemTime)> {
        let mut v: Vec<_> = std::fs::read_dir(d.join("policies"))
            .unwrap()
            .map(|e| {
                let p = e.unwrap().path().join("checkpoint.bin");
                let t = std::fs::metadata(&p).unwrap().modified().unwrap();
                (p, t)
            })
            .collect();
        v.sort();
        v
    };
    let before = stamps(&dir);
    // Per seed: co-optimisation 3 sub-policies + per distribution (2 DR, ξ̂-conditioned, 4
    // mixers); robot-only 3 + per distribution (2 DR, ξ̂-conditioned, 1 mixer).
    assert_eq!(before.len(), 2 * (3 + 2 * 7) + 2 * (3 + 2 * 4));
    let again = BlendOptions {
        noisy_sigma: 0.2,
        ..opts.clone()
    };
    let r2 = blend::run_blend(&Backend::Cpu, &again, &dir, &|_, _, _| {}).unwrap();
    assert_eq!(stamps(&dir), before);
    let pick = |r: &blend::BlendResults, m: &str| {
        r.summary
            .iter()
            .filter(|x| x.method == m)
            .map(|x| (x.mean_return, x.ci_low, x.ci_high))
            .collect::<Vec<_>>()
    };
    for m in [
        "blend_true_convex",
        "domain_randomization",
        "oracle_selector",
    ] {
        assert_eq!(pick(&r, m), pick(&r2, m), "{m}");
    }
    // The report regenerates from the saved files alone.
    let (episodes, saved) = blend::load(&dir).unwrap();
    assert_eq!(saved.summary, r2.summary);
    let text = paramix::experiments::blend_report::regenerate(&dir, &episodes, &saved).unwrap();
    assert!(text.contains("## co_optimisation, mixers and baselines trained on mixture"));
    // Another adapter evaluates again (kept evaluations are keyed by the adapter, which the
    // results name) and trains nothing; a subset of the methods trains nothing either.
    let evals = || {
        std::fs::read_dir(dir.join("partial"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("blend_eval_")
            })
            .count()
    };
    let kept = evals();
    let subset = BlendOptions {
        mixers: vec![MixerKind::Convex],
        mixer_train: vec![MixerTrain::Mixture],
        settings: vec![again.settings[0].clone()],
        ..again.clone()
    };
    let r3 = blend::run_blend(&Backend::CpuSerial, &subset, &dir, &|_, _, _| {}).unwrap();
    assert_eq!(stamps(&dir), before);
    let cells: usize = r3
        .summary
        .iter()
        .filter(|s| s.method != "oracle_selector")
        .map(|s| s.seeds)
        .sum();
    assert_eq!(
        evals(),
        kept + cells,
        "one new evaluation per cell and seed"
    );
    assert_eq!(r3.adapter, "cpu-serial");
}

#[test]
fn bad_blend_flags_are_refused_naming_the_value() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("bad");
    let out = out.to_str().unwrap();
    for (flag, value, needles) in [
        ("--mixer", "bogus", &["bogus", "mixer"][..]),
        ("--mixer", "linear,linear", &["linear", "twice"][..]),
        ("--seeds", "0", &["seeds", "0"][..]),
        ("--mixer-train", "x", &["`x`", "mixer-train"][..]),
    ] {
        let o =
            crate::common::paramix(&["experiment", "blend", "--quick", flag, value, "--out", out]);
        crate::common::assert_refused(&o, &format!("{flag} {value}"), needles);
    }
    assert!(
        !tmp.path().join("bad").join("policies").exists(),
        "training started"
    );
    let o = crate::common::paramix(&["experiment", "blend", "--seeds", "-1", "--out", out]);
    crate::common::assert_refused(&o, "--seeds -1", &["-1"]);
}

#[test]
fn a_state_dependent_mixer_sees_the_state_and_weights_sum_to_one() {
    use paramix::blend::MixerKind;
    let tmp = tempfile::tempdir().unwrap();
    let subs = two_subs(tmp.path());
    let n = 5;
    let env = inner(n);
    let od = env.spec().obs_dim();
    let bank = PolicyBank::load(&subs, env.spec()).unwrap();
    let est = Box::new(Oracle::new(env.as_ref(), &NAMES, 0.0, 0, 0).unwrap());
    let mut b = BlendEnv::with_mixer(env, bank, est, MixerKind::Gated).unwrap();
    assert_eq!(b.spec().obs_dim(), 5 + od);
    let obs = b.reset(2).unwrap();
    // (ξ, s): the true ξ, then the inner env's own observation.
    let mut plain = inner(n);
    let s0 = plain.reset(2).unwrap();
    let xi = plain.xi().unwrap();
    for e in 0..n {
        assert_eq!(&obs[e * (5 + od)..e * (5 + od) + 5], &xi[e * 5..e * 5 + 5]);
        assert_eq!(
            &obs[e * (5 + od) + 5..(e + 1) * (5 + od)],
            &s0[e * od..(e + 1) * od]
        );
    }
    let z: Vec<f32> = (0..n * 2).map(|i| (i % 3) as f32 - 1.0).collect();
    b.step(&z).unwrap();
    for w in b.weights().chunks(2) {
        assert!((w[0] + w[1] - 1.0).abs() < 1e-5, "{w:?}");
    }
    // z = (z₀, z₁): w₀ = 1/(1 + e^{z₁ − z₀}).
    let want = 1.0 / (1.0 + (z[1] - z[0]).exp());
    assert!((b.weights()[0] - want).abs() < 1e-5);
}

#[test]
fn an_interrupted_mixer_training_resumes_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let subs = two_subs(tmp.path());
    let mut c = PpoConfig::preset(EnvName::Assist);
    c.env = EnvConfig::Assist(blend::env_config(
        paramix::envs::assist::Mode::CoOptimisation,
        Impairment::General,
    ));
    c.num_envs = 8;
    c.anneal_lr = false;
    c.checkpoint_every = 1;
    let per_update = (c.num_envs * c.steps_per_env) as u64;
    let make = |c: &PpoConfig| -> paramix::Result<Box<dyn VecEnv>> {
        let env = c.env.make(
            c.num_envs,
            &Backend::Cpu,
            RunnerOptions {
                desync: c.desync,
                ..RunnerOptions::default()
            },
        )?;
        let bank = PolicyBank::load(&subs, env.spec())?;
        let est = Box::new(Oracle::new(env.as_ref(), &NAMES, 0.0, 0, 0)?);
        Ok(Box::new(BlendEnv::new(env, bank, est)?))
    };
    // Uninterrupted: four updates.
    let whole = tmp.path().join("whole");
    let four = PpoConfig {
        total_steps: 4 * per_update,
        ..c.clone()
    };
    run::train_on(four, &whole, false, &make, &mut |_, _| {}).unwrap();
    // Stopped after two (the checkpoint a kill would leave), then resumed to four.
    let cut = tmp.path().join("cut");
    let two = PpoConfig {
        total_steps: 2 * per_update,
        ..c.clone()
    };
    run::train_on(two, &cut, false, &make, &mut |_, _| {}).unwrap();
    let mut ck = Checkpoint::load(&cut).unwrap();
    ck.state.config.total_steps = 4 * per_update;
    ck.save(&cut.join("checkpoint.bin")).unwrap();
    run::train_on(c, &cut, true, &make, &mut |_, _| {}).unwrap();
    let (a, b) = (
        Checkpoint::load(&whole).unwrap(),
        Checkpoint::load(&cut).unwrap(),
    );
    assert_eq!(a.state.update, 4);
    assert!(a.env == b.env, "the env batches differ after the resume");
    assert_eq!(a.state.obs_norm, b.state.obs_norm);
    let key = |k: &Checkpoint| {
        k.state
            .history
            .iter()
            .map(|m| {
                (
                    m.global_step,
                    m.policy_loss.to_bits(),
                    m.value_loss.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(key(&a), key(&b));
    // The burnpack bytes carry random parameter ids: compare what the weights do.
    let spec = make(&a.state.config).unwrap().spec().clone();
    let rows: Vec<f32> = (0..40).map(|i| (i % 7) as f32 * 0.1).collect();
    let act = |k: &Checkpoint| {
        Policy::from_checkpoint(k, spec.clone())
            .unwrap()
            .act(&rows)
            .unwrap()
    };
    assert_eq!(act(&a), act(&b));
}

#[test]
fn report_only_without_results_names_the_missing_file() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("empty");
    std::fs::create_dir_all(&out).unwrap();
    let o = crate::common::paramix(&[
        "experiment",
        "blend",
        "--report-only",
        "--out",
        out.to_str().unwrap(),
    ]);
    crate::common::assert_refused(&o, "report-only without results", &["results.json"]);
    // Options of a run do not apply to redrawing one.
    let o = crate::common::paramix(&[
        "experiment",
        "blend",
        "--report-only",
        "--episodes",
        "5",
        "--out",
        out.to_str().unwrap(),
    ]);
    crate::common::assert_refused(&o, "report-only with --episodes", &["--report-only"]);
}

#[test]
fn an_impossible_episode_count_is_refused_before_any_training() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("big");
    let o = crate::common::paramix(&[
        "experiment",
        "blend",
        "--quick",
        "--episodes",
        "100000000000",
        "--out",
        out.to_str().unwrap(),
    ]);
    crate::common::assert_refused(&o, "1e11 episodes", &["episodes"]);
    assert!(!out.join("policies").exists(), "training started");
    let o = crate::common::paramix(&[
        "experiment",
        "blend",
        "--episodes",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    crate::common::assert_refused(&o, "0 episodes", &["episodes"]);
}
