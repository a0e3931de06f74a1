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
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("blend");
    let opts = BlendOptions::tiny();
    let r = blend::run_blend(&Backend::Cpu, &opts, &dir, &|_, _, _| {}).unwrap();
    // Co-optimisation: 4 blends, 2 DR, 3 sub-policies, scripted; robot-only: 2 blends, 2 DR,
    // 3 sub-policies, scripted. Four conditions each.
    let count = |s: &str| r.summary.iter().filter(|x| x.setting == s).count();
    assert_eq!(count("co_optimisation"), 4 * 10);
    assert_eq!(count("robot_only"), 4 * 8);
    for row in &r.summary {
        assert_eq!(row.episodes, opts.episodes);
        assert!(row.mean_scratches >= 0.0 && row.std_scratches >= 0.0);
        assert!((0.0..=1.0).contains(&row.success_rate));
        assert!(row.mean_return.is_finite());
        if row.method == "scripted" {
            assert_eq!(row.env_steps, 0);
        } else {
            assert!(row.env_steps > 0 && row.train_seconds > 0.0, "{row:?}");
        }
    }
    // The blend's budget is the sub-policies' and the mixer's; DR's equals it.
    let g = |m: &str| {
        r.summary
            .iter()
            .find(|x| x.setting == "co_optimisation" && x.condition == "general" && x.method == m)
            .unwrap()
            .env_steps
    };
    assert_eq!(g("blend_true"), g("domain_randomization"));
    assert_eq!(
        g("blend_true"),
        3 * g("sub_weakness") + g("domain_randomization_mixer_budget")
    );
    for f in [
        "summary.json",
        "episodes.csv",
        "results.json",
        "report.md",
        "figures/scratches_co_optimisation_general.png",
        "figures/sample_efficiency_co_optimisation.svg",
        "figures/mixer_weights_co_optimisation.png",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + (40 + 32) * opts.episodes);
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains("holds") && report.contains("blend_ukf"),
        "{report}"
    );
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
    assert_eq!(
        before.len(),
        2 * 6,
        "sub-policies, mixer and DR runs of both settings"
    );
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
            .map(|x| x.mean_return)
            .collect::<Vec<_>>()
    };
    assert_eq!(pick(&r, "blend_true"), pick(&r2, "blend_true"));
    assert_eq!(
        pick(&r, "domain_randomization"),
        pick(&r2, "domain_randomization")
    );
    // The report regenerates from the saved files alone.
    let (episodes, saved) = blend::load(&dir).unwrap();
    assert_eq!(saved.summary, r2.summary);
    let text = paramix::experiments::blend_report::regenerate(&dir, &episodes, &saved).unwrap();
    assert!(text.contains("## co_optimisation"));
    // Another adapter evaluates again (kept evaluations are keyed by the adapter, which the
    // results name) and trains nothing.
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
    let r3 = blend::run_blend(&Backend::CpuSerial, &again, &dir, &|_, _, _| {}).unwrap();
    assert_eq!(stamps(&dir), before);
    assert_eq!(
        evals(),
        kept + r3.summary.len(),
        "one new evaluation per cell"
    );
    assert_eq!(r3.adapter, "cpu-serial");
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
