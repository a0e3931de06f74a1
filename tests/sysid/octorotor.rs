//! System identification: the UKF and particle-filter kernels against their Rust twins,
//! determinism, the UKF's accuracy band after a mid-flight fault, and bad input.

use paramix::app::identify::{identify, parse_fault, IdentifySpec};
use paramix::engine::FusedFilter;
use paramix::envs::octorotor::{Decision, OctoConfig, Octorotor, NOMINAL_GAINS};
use paramix::sysid::octorotor::model::SensorNoise;
use paramix::sysid::octorotor::pf::{Pf, PfConfig};
use paramix::sysid::octorotor::ukf::{Ukf, UkfConfig};
use paramix::sysid::{Estimate, Estimator, Method};
use paramix::{Backend, GpuRunner, RunnerOptions, VecEnv};

use crate::common::{json_line, paramix as run_cli, stderr};
use crate::gpu_or_skip;

const NOISE: SensorNoise = SensorNoise {
    w: 2.0,
    v: 0.0,
    i: 0.05,
};

fn octo_config() -> OctoConfig {
    OctoConfig {
        decision: Decision::Every(1),
        term_dist: 1e6,
        ..OctoConfig::default()
    }
}

/// A GPU batch of `n` octorotors recording 10 rows per dispatch, motor 3 at 1..6 × R0.
fn gpu_batch(ctx: std::sync::Arc<paramix::GpuContext>, n: usize) -> GpuRunner<Octorotor> {
    fused_batch(ctx, n, None)
}

/// [`gpu_batch`] with `filter` fused into its step kernel.
fn fused_batch(
    ctx: std::sync::Arc<paramix::GpuContext>,
    n: usize,
    filter: Option<FusedFilter>,
) -> GpuRunner<Octorotor> {
    let opts = RunnerOptions {
        measure_steps: 10,
        measure_sigma: NOISE.measure_sigma(),
        filter,
        ..RunnerOptions::default()
    };
    let mut env = GpuRunner::new(ctx, Octorotor::new(octo_config()).unwrap(), n, opts).unwrap();
    env.reset(3).unwrap();
    let p = env.spec().num_params();
    let mut xi = env.xi().unwrap();
    for e in 0..n {
        xi[e * p + 2] = 1.0 + 5.0 * e as f32 / n as f32;
    }
    env.set_xi(&(0..n).collect::<Vec<_>>(), &xi).unwrap();
    env
}

fn fly(env: &mut dyn VecEnv, filters: &mut [&mut dyn Estimator], dispatches: usize) {
    let gains = NOMINAL_GAINS.repeat(env.num_envs());
    for _ in 0..dispatches {
        env.rollout(&gains, 10).unwrap();
        for f in filters.iter_mut() {
            f.update(env, 10).unwrap();
        }
    }
}

fn max_rel_diff(a: &Estimate, b: &Estimate) -> f32 {
    a.mean
        .iter()
        .zip(&b.mean)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1e-6))
        .fold(0.0, f32::max)
}

/// Two UKF states `[env][half][field][lane]` agree (envs `skip` left out): θ (field 1 of
/// 5) and the covariances to rounding, ω to the sensor's scale.
fn assert_ukf_states_agree(a: &[f32], b: &[f32], skip: &[usize], what: &str) {
    assert_eq!(a.len(), b.len());
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        let env = k / 40;
        if skip.contains(&env) {
            continue;
        }
        let field = (k / 4) % 5;
        let tol = match field {
            0 => 1e-2,
            1 => 1e-4,
            _ => 5e-3 * y.abs().max(1e-6),
        };
        assert!(
            (x - y).abs() <= tol,
            "{what}: state[{k}] (env {env}, field {field}) kernel {x} twin {y}"
        );
    }
}

#[test]
fn ukf_kernel_matches_its_rust_twin() {
    let ctx = gpu_or_skip!();
    let cfg = octo_config();
    for use_current in [false, true] {
        let mut env = gpu_batch(ctx.clone(), 96);
        let ucfg = UkfConfig {
            use_current,
            ..UkfConfig::default()
        };
        let mut dev = Ukf::new(&mut env, &cfg, ucfg.clone(), NOISE).unwrap();
        let mut host = Ukf::on_host(&mut env, &cfg, ucfg, NOISE).unwrap();
        fly(&mut env, &mut [&mut dev, &mut host], 30);
        let (a, b) = (
            dev.raw_state(&mut env).unwrap(),
            host.raw_state(&mut env).unwrap(),
        );
        assert_ukf_states_agree(&a, &b, &[], &format!("current {use_current}"));
        let (ea, eb) = (
            dev.estimate(&mut env).unwrap(),
            host.estimate(&mut env).unwrap(),
        );
        assert!(max_rel_diff(&ea, &eb) < 1e-4);
        // And the filter did identify the fault (it is not comparing two priors).
        for e in [0, 50, 95] {
            let truth = 1.0 + 5.0 * e as f32 / 96.0;
            let got = ea.row(e)[2];
            assert!(
                (got - truth).abs() < 0.05 * truth,
                "env {e}: R̂3 {got} vs {truth}"
            );
        }
    }
}

/// The UKF fused into the step kernel filters every row as the env takes it; the batch
/// records the same rows for the twin on the host, which it matches as closely as the
/// separate kernel does. A host reset puts exactly the asked envs back to the prior before
/// the next step (and at once for `estimate`), and the same seed gives the same estimates.
#[test]
fn fused_ukf_matches_its_rust_twin_and_resets_by_flag() {
    let ctx = gpu_or_skip!();
    let cfg = octo_config();
    let ucfg = UkfConfig::default();
    let n = 96;
    let run = |reset: bool| {
        let filter = Ukf::fused_filter(&cfg, &ucfg, NOISE).unwrap();
        let mut env = fused_batch(ctx.clone(), n, Some(filter));
        let mut fused = Ukf::new(&mut env, &cfg, ucfg.clone(), NOISE).unwrap();
        assert!(fused.is_fused());
        let mut host = Ukf::on_host(&mut env, &cfg, ucfg.clone(), NOISE).unwrap();
        fly(&mut env, &mut [&mut fused, &mut host], 30);
        if reset {
            fused.reset(&[5, 6, 40]).unwrap();
            host.reset(&[5, 6, 40]).unwrap();
        }
        let (a, b) = (
            fused.raw_state(&mut env).unwrap(),
            host.raw_state(&mut env).unwrap(),
        );
        let e = fused.estimate(&mut env).unwrap();
        let h = host.estimate(&mut env).unwrap();
        (env, fused, host, a, b, e, h)
    };
    let (mut env, mut fused, mut host, a, b, e, h) = run(true);
    // The state read straight after the flags were set is the pre-reset one; compare
    // the envs that were not reset.
    assert_ukf_states_agree(&a, &b, &[5, 6, 40], "fused");
    assert!(max_rel_diff(&e, &h) < 1e-4, "{}", max_rel_diff(&e, &h));
    let p0 = UkfConfig::default().p0_theta;
    for env_i in [5, 6, 40] {
        assert!(e.row(env_i).iter().all(|&r| r == 1.0), "{:?}", e.row(env_i));
        assert!((e.std[env_i * 8] - p0).abs() < 1e-6);
    }
    // The unreset envs identified the fault; the reset ones do again after more rows.
    for env_i in [0, 50, 95] {
        let truth = 1.0 + 5.0 * env_i as f32 / n as f32;
        assert!(
            (e.row(env_i)[2] - truth).abs() < 0.05 * truth,
            "env {env_i}"
        );
    }
    fly(&mut env, &mut [&mut fused, &mut host], 30);
    let (e2, h2) = (
        fused.estimate(&mut env).unwrap(),
        host.estimate(&mut env).unwrap(),
    );
    assert!(max_rel_diff(&e2, &h2) < 1e-4, "{}", max_rel_diff(&e2, &h2));
    let truth = 1.0 + 5.0 * 40.0 / n as f32;
    assert!(
        (e2.row(40)[2] - truth).abs() < 0.05 * truth,
        "{:?}",
        e2.row(40)
    );
    // Same seed, same estimates, bit for bit.
    let (_, _, _, _, _, again, _) = run(true);
    assert_eq!(e, again);
    // A batch fused with other settings is refused by name; a CPU batch refuses the filter.
    let other = UkfConfig {
        q_theta: 0.01,
        ..UkfConfig::default()
    };
    let err = Ukf::new(&mut env, &cfg, other, NOISE)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("other settings"), "{err}");
    let opts = RunnerOptions {
        filter: Some(Ukf::fused_filter(&cfg, &ucfg, NOISE).unwrap()),
        ..RunnerOptions::default()
    };
    let model = Octorotor::new(cfg.clone()).unwrap();
    let err = paramix::CpuRunner::new(model, 4, opts)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("fused"), "{err}");
}

#[test]
fn pf_kernel_matches_its_rust_twin() {
    let ctx = gpu_or_skip!();
    let cfg = octo_config();
    let mut env = gpu_batch(ctx, 32);
    let pcfg = PfConfig {
        particles: 64,
        ..PfConfig::default()
    };
    let mut dev = Pf::new(&mut env, &cfg, pcfg.clone(), NOISE, 9, 0).unwrap();
    let mut host = Pf::on_host(&mut env, &cfg, pcfg, NOISE, 9, 0).unwrap();
    let prior = dev.estimate(&mut env).unwrap();
    assert!(max_rel_diff(&prior, &host.estimate(&mut env).unwrap()) < 1e-5);
    // Same draws, the same arithmetic and the same exp/ln/normals (`sysid::fmath`). Not the
    // same bits even on a software adapter: its shader compiler may reassociate a product
    // with a constant or fuse a multiply-add (WGSL cannot mark an expression exact), and a
    // resampling decision that flips on such a last bit moves that lane a little. So the
    // check is "almost every lane equal to rounding, none far"; lanes still converging on a
    // large fault (a wide posterior) are only counted, and must be few.
    let truth: Vec<f32> = (0..32 * 8)
        .map(|i| {
            if i % 8 == 2 {
                1.0 + 5.0 * (i / 8) as f32 / 32.0
            } else {
                1.0
            }
        })
        .collect();
    let mut a = prior;
    for (dispatches, share) in [(2, 0.9), (18, 0.8)] {
        fly(&mut env, &mut [&mut dev, &mut host], dispatches);
        a = dev.estimate(&mut env).unwrap();
        let b = host.estimate(&mut env).unwrap();
        let diffs: Vec<f32> = a
            .mean
            .iter()
            .zip(&b.mean)
            .map(|(x, y)| (x - y).abs() / y)
            .collect();
        let close = diffs.iter().filter(|d| **d < 1e-3).count();
        eprintln!(
            "pf parity after {dispatches} more dispatches: {close} of {} lanes within 1e-3",
            diffs.len()
        );
        let converging =
            |i: usize| dispatches > 2 && (b.mean[i] - truth[i]).abs() > 0.05 * truth[i];
        let worst = (0..diffs.len())
            .filter(|&i| !converging(i))
            .map(|i| diffs[i])
            .fold(0.0, f32::max);
        let still = (0..diffs.len()).filter(|&i| converging(i)).count();
        assert!(
            close as f32 >= share * diffs.len() as f32 && worst < 0.02 && still <= 8,
            "after {dispatches} more dispatches {close} of {} lanes agree; worst {worst} \
             ({still} lanes still converging left out)",
            diffs.len()
        );
    }
    // And the filters did move off the prior (R̂3 = 1) to the fault, the largest (5.8 ×)
    // still converging with 64 particles two seconds in.
    for e in [0, 31] {
        let truth = 1.0 + 5.0 * e as f32 / 32.0;
        assert!(
            (a.row(e)[2] - truth).abs() < 0.2 * truth,
            "env {e}: {}",
            a.row(e)[2]
        );
    }
}

/// A reset naming an env outside the batch is a clear error from every estimator, never
/// a panic (CPU batches of both envs).
#[test]
fn a_reset_outside_the_batch_is_refused_by_name() {
    use paramix::envs::assist::{Assist, AssistConfig, Mode};
    use paramix::sysid::assist::model::AssistNoise;
    use paramix::sysid::assist::pf::{AssistPf, AssistPfConfig};
    use paramix::sysid::assist::ukf::{AssistUkf, AssistUkfConfig};
    use paramix::sysid::oracle::Oracle;
    use paramix::CpuRunner;
    let n = 4;
    let cfg = octo_config();
    let opts = RunnerOptions {
        measure_steps: 10,
        ..RunnerOptions::default()
    };
    let mut octo = CpuRunner::new(Octorotor::new(cfg.clone()).unwrap(), n, opts).unwrap();
    let assist_cfg = AssistConfig {
        mode: Mode::CoOptimisation,
        ..AssistConfig::default()
    };
    let model = Assist::new(assist_cfg).unwrap();
    let consts = model.consts;
    let opts = RunnerOptions {
        measure_steps: 1,
        ..RunnerOptions::default()
    };
    let mut assist = CpuRunner::new(model, n, opts).unwrap();
    let noise = AssistNoise::default();
    let mut filters: Vec<Box<dyn Estimator>> = vec![
        Box::new(Oracle::new(&octo, &["r1"], 0.0, 0, 0).unwrap()),
        Box::new(Ukf::new(&mut octo, &cfg, UkfConfig::default(), NOISE).unwrap()),
        Box::new(Pf::new(&mut octo, &cfg, PfConfig::default(), NOISE, 0, 0).unwrap()),
        Box::new(AssistUkf::new(&mut assist, consts, AssistUkfConfig::default(), noise).unwrap()),
        Box::new(
            AssistPf::new(&mut assist, consts, AssistPfConfig::default(), noise, 0, 0).unwrap(),
        ),
    ];
    for f in filters.iter_mut() {
        f.reset(&[n - 1]).unwrap();
        let e = f.reset(&[0, n]).unwrap_err().to_string();
        assert!(
            e.contains("env 4 outside the batch of 4"),
            "{}: {e}",
            f.method()
        );
    }
}

#[test]
fn same_seed_gives_the_same_estimates() {
    let ctx = gpu_or_skip!();
    let cfg = octo_config();
    let run = || {
        let mut env = gpu_batch(ctx.clone(), 16);
        let mut ukf = Ukf::new(&mut env, &cfg, UkfConfig::default(), NOISE).unwrap();
        let pcfg = PfConfig {
            particles: 32,
            ..PfConfig::default()
        };
        let mut pf = Pf::new(&mut env, &cfg, pcfg, NOISE, 5, 0).unwrap();
        fly(&mut env, &mut [&mut ukf, &mut pf], 10);
        (
            ukf.estimate(&mut env).unwrap(),
            pf.estimate(&mut env).unwrap(),
        )
    };
    let (u1, p1) = run();
    let (u2, p2) = run();
    assert_eq!(u1, u2);
    assert_eq!(p1, p2);
}

/// The band: σ_ω = 2 rad/s, motor 3 going to 1–10 × R0 at t = 2 s in the step
/// flight; by t = 3 s the faulted rotor's R̂ is within 3 % for ≥ 95 % of 1024 envs and
/// every healthy rotor's too. The noisy oracle (σ = 0.5 R0) on the same flights is far off.
/// 1024 envs of the step flight, motor 3 jumping to 1–10 × R0 at t = 2 s, 3 s, σ_ω = 2 rad/s.
fn step_fault_spec(methods: Vec<Method>) -> IdentifySpec {
    IdentifySpec {
        methods,
        envs: 1024,
        faults: vec![parse_fault("3:1..10@2").unwrap()],
        seconds: 3.0,
        noise: SensorNoise {
            w: 2.0,
            v: 0.0,
            i: 0.0,
        },
        ..IdentifySpec::default()
    }
}

#[test]
fn ukf_identifies_a_mid_flight_fault_within_three_percent() {
    let spec = step_fault_spec(vec![Method::Ukf, Method::Noisy]);
    let out = identify(&spec, &Backend::Cpu, false).unwrap();
    let ukf = &out.runs[0].summary;
    for (name, p) in &ukf.params {
        assert!(
            p.within_band >= 0.95 && p.band == "3 % of the truth",
            "{name}: only {:.1} % of envs within {}",
            100.0 * p.within_band,
            p.band
        );
    }
    // Before the fault (t = 1.9 s) the faulted rotor read healthy.
    let run = &out.runs[0];
    let k = run
        .times
        .iter()
        .position(|t| (*t - 1.9).abs() < 1e-3)
        .unwrap();
    let before = &run.estimates[k];
    let ok = (0..1024)
        .filter(|&e| (before.row(e)[2] - 1.0).abs() < 0.03)
        .count();
    assert!(ok >= 973, "{ok} envs healthy within 3 % before the fault");
    let noisy = &out.runs[1].summary;
    assert!(
        noisy.params["r1"].rel_rmse > 0.3,
        "{:?}",
        noisy.params["r1"]
    );
}

#[test]
fn bad_identification_input_is_named() {
    for (s, what) in [
        ("9:2@1", "motor 9"),
        ("3:0@1", "multiplier 0"),
        ("3:2@-1", "fault time -1"),
        ("3:2@x", "not a number"),
        ("3-2", "no `:`"),
    ] {
        let e = parse_fault(s).unwrap_err().to_string();
        assert!(e.contains(what), "{s}: {e}");
    }
    let base = IdentifySpec {
        envs: 4,
        seconds: 1.0,
        ..IdentifySpec::default()
    };
    let late = IdentifySpec {
        faults: vec![parse_fault("3:2@1.5").unwrap()],
        ..base.clone()
    };
    assert!(late
        .validate()
        .unwrap_err()
        .to_string()
        .contains("outside the 1 s flight"));
    for w in [-1.0, f32::NAN] {
        let s = IdentifySpec {
            noise: SensorNoise { w, v: 0.0, i: 0.0 },
            ..base.clone()
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(
            e.contains("sigma of w") && e.contains(&w.to_string()),
            "{e}"
        );
    }
    let s = IdentifySpec {
        pf: PfConfig {
            particles: 0,
            ..PfConfig::default()
        },
        ..base.clone()
    };
    assert!(s
        .validate()
        .unwrap_err()
        .to_string()
        .contains("0 particles"));
    let e = "kalman".parse::<Method>().unwrap_err().to_string();
    assert!(e.contains("kalman") && e.contains("ukf, pf, spm"), "{e}");
}

/// The same band on the device, where `identify` runs the UKF inside the step kernel (the
/// fused filter; nothing recorded): ≥ 95 % of 1024 envs within 3 % on every rotor at 3 s.
#[test]
fn the_fused_ukf_meets_the_band_in_identify_on_the_device() {
    let ctx = gpu_or_skip!();
    let spec = step_fault_spec(vec![Method::Ukf]);
    let out = identify(&spec, &Backend::Wgpu(ctx), false).unwrap();
    for (name, p) in &out.runs[0].summary.params {
        assert!(
            p.within_band >= 0.95,
            "{name}: only {:.1} % of envs within {}",
            100.0 * p.within_band,
            p.band
        );
    }
}

#[test]
fn identify_cli_prints_one_json_line_per_method_and_writes_results() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("id");
    let o = run_cli(&[
        "identify",
        "--backend",
        "cpu",
        "--envs",
        "8",
        "--seconds",
        "1",
        "--method",
        "ukf,oracle",
        "--fault",
        "3:8@0.5",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json_line(&o);
    for key in [
        "env",
        "method",
        "envs",
        "seconds",
        "adapter",
        "updates_per_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["method"], "ukf");
    let r3 = &v["params"]["r3"];
    assert!(r3["rmse"].as_f64().unwrap() < 0.3, "{r3}");
    assert!(r3.get("settle_time").is_some() && r3.get("rel_rmse").is_some());
    assert_eq!(String::from_utf8_lossy(&o.stdout).lines().count(), 2);
    for f in [
        "summary.json",
        "estimates.csv",
        "measurements_env0.csv",
        "convergence.png",
        "convergence.svg",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let m = std::fs::read_to_string(out.join("measurements_env0.csv")).unwrap();
    assert_eq!(m.lines().count(), 101, "a header and 100 control steps");
    for (args, flag) in [
        (vec!["--method", "ukf", "--particles", "64"], "--particles"),
        (vec!["--method", "pf", "--use-current"], "--use-current"),
        (
            vec!["--method", "ukf", "--oracle-sigma", "0.2"],
            "--oracle-sigma",
        ),
        (vec!["--method", "ukf", "--sigma-i", "0.1"], "--sigma-i"),
    ] {
        let mut a = vec![
            "identify",
            "--backend",
            "cpu",
            "--envs",
            "2",
            "--seconds",
            "0.1",
        ];
        a.extend(args);
        let o = run_cli(&a);
        assert!(
            !o.status.success() && stderr(&o).contains(flag),
            "{flag}: {}",
            stderr(&o)
        );
    }
    let o = run_cli(&[
        "identify",
        "--backend",
        "cpu",
        "--method",
        "spm",
        "--spm-steps",
        "0",
        "--envs",
        "2",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("spm steps"), "{}", stderr(&o));
    let o = run_cli(&[
        "identify",
        "--backend",
        "cpu",
        "--envs",
        "2",
        "--seconds",
        "1",
        "--fault",
        "3:2@4",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("outside"), "{}", stderr(&o));
}

/// `fly --fault 3:8@5` flies the healthy trajectory bit for bit until t = 5 s and departs
/// from it after; the fault from t = 0 is another flight again.
#[test]
fn fly_with_a_fault_from_five_seconds_is_healthy_until_then() {
    use paramix::app::fly::{fly, FlySpec};
    use paramix::envs::octorotor::TRACE_DIM;
    let flight = |fault: Option<&str>| {
        let spec = FlySpec {
            faults: fault
                .map(|f| vec![parse_fault(f).unwrap()])
                .unwrap_or_default(),
            seconds: 10.0,
            ..FlySpec::default()
        };
        fly(&spec, &Backend::Cpu).unwrap()
    };
    let (healthy, late, early) = (flight(None), flight(Some("3:8@5")), flight(Some("3:8")));
    let x = |f: &paramix::app::fly::Flight, t: usize| f.trace[t * TRACE_DIM + 1];
    for t in 0..500 {
        assert_eq!(x(&healthy, t), x(&late, t), "step {t}");
    }
    let gap = |a: &paramix::app::fly::Flight, b: &paramix::app::fly::Flight, t: usize| {
        (x(a, t) - x(b, t)).abs()
    };
    assert!(gap(&healthy, &late, 999) > 0.05, "the fault acts after 5 s");
    assert!(
        gap(&early, &late, 400) > 0.05,
        "a fault from t = 0 is another flight"
    );
    assert!(late.summaries[0].mean_tracking_error > healthy.summaries[0].mean_tracking_error);
    // The segments join into one trajectory: a row per step, continuous across t = 5 s, and
    // the summary's final position is the last row's.
    assert_eq!(late.trace.len(), 1000 * TRACE_DIM);
    assert!((x(&late, 500) - x(&late, 499)).abs() < 0.05);
    let last = &late.trace[999 * TRACE_DIM..];
    assert_eq!(
        late.summaries[0].final_position,
        [last[1], last[2], last[3]]
    );
    assert!((last[1] - 5.0).abs() < 2.0, "x at 10 s: {}", last[1]);
}
