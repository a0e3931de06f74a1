//! PPO with burn on the engine's own wgpu device (feature `learn-wgpu`, run here on the
//! software adapter): the device-resident rollout gives the host rollout's numbers, and a
//! shared-device run trains, checkpoints and resumes bit for bit.

use std::time::Instant;

use paramix::envs::EnvName;

use crate::common::{json_line, paramix, stderr};
use paramix::ppo::checkpoint::Checkpoint;
use paramix::ppo::rollout::{Rollout, Rows};
use paramix::ppo::{train, LearnDevice, PpoConfig, RunnerKind};

fn config(share: bool) -> PpoConfig {
    PpoConfig {
        num_envs: 64,
        steps_per_env: 8,
        total_steps: 64 * 8 * 2,
        epochs: 1,
        minibatches: 2,
        device: LearnDevice::Wgpu,
        runner: RunnerKind::Wgpu,
        share_device: share,
        ..PpoConfig::preset(EnvName::Pendulum)
    }
}

/// The learner, or `None` after `no_adapter` (named after `test`) where there is no adapter.
fn learner(test: &str, share: bool) -> Option<train::Learner> {
    match train::Learner::new(config(share), None) {
        Ok(l) => Some(l),
        Err(e) if e.to_string().contains("no ") && e.to_string().contains("adapter") => {
            crate::common::no_adapter(test, "whole test", &e.to_string());
            None
        }
        Err(e) => panic!("{e}"),
    }
}

fn close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0f32, f32::max);
    assert!(worst <= tol, "{what}: worst relative difference {worst}");
}

fn host_rows(r: &Rows) -> Vec<f32> {
    r.to_host().unwrap()
}

#[test]
fn device_resident_rollout_matches_the_host_rollout() {
    let (Some(mut dev), Some(mut hst)) = (
        learner(crate::test_name!(), true),
        learner(crate::test_name!(), false),
    ) else {
        return;
    };
    assert!(dev.on_device() && !hst.on_device());
    let (a, b): (Rollout, Rollout) = (dev.collect().unwrap(), hst.collect().unwrap());
    assert!(matches!(a.obs, Rows::Device(_)) && matches!(b.obs, Rows::Host(_)));
    close("observations", &host_rows(&a.obs), &host_rows(&b.obs), 1e-4);
    close(
        "actions",
        &host_rows(&a.actions),
        &host_rows(&b.actions),
        1e-4,
    );
    close("log-probabilities", &a.logp, &b.logp, 1e-4);
    close("values", &a.values, &b.values, 1e-4);
    close("rewards", &a.rewards, &b.rewards, 1e-4);
    close("last values", &a.last_values, &b.last_values, 1e-4);
    assert_eq!(a.terminated, b.terminated);
    assert_eq!(a.ended, b.ended);
    assert_eq!(a.episodes.len(), b.episodes.len());
    for (x, y) in dev.obs_norm.stats.mean.iter().zip(&hst.obs_norm.stats.mean) {
        assert!((x - y).abs() < 1e-5, "normaliser means {x} vs {y}");
    }
    // The current observation reads back the same from the device.
    close(
        "current observation",
        &dev.current_obs().unwrap(),
        &hst.current_obs().unwrap(),
        1e-4,
    );
}

#[test]
fn a_shared_device_run_trains_and_resumes_bit_for_bit() {
    let Some(mut straight) = learner(crate::test_name!(), true) else {
        return;
    };
    let start = Instant::now();
    let m1 = straight.step(start).unwrap();
    let m2 = straight.step(start).unwrap();
    assert!(m1.policy_loss.is_finite() && m2.value_loss.is_finite());
    let mut split = learner(crate::test_name!(), true).unwrap();
    let s1 = split.step(start).unwrap();
    assert_eq!(
        s1.policy_loss, m1.policy_loss,
        "same seed, same first update"
    );
    let bytes = Checkpoint::of(&mut split, 0.0).unwrap().to_bytes().unwrap();
    drop(split);
    let mut resumed = Checkpoint::from_bytes(&bytes, "memory")
        .unwrap()
        .into_learner(None)
        .unwrap();
    assert!(resumed.on_device());
    let s2 = resumed.step(start).unwrap();
    assert_eq!(
        (s2.policy_loss, s2.value_loss, s2.approx_kl),
        (m2.policy_loss, m2.value_loss, m2.approx_kl),
        "the resumed second update"
    );
    assert_eq!(
        resumed.current_obs().unwrap(),
        straight.current_obs().unwrap()
    );
}

/// `paramix train` with `device = "wgpu"` and `runner = "wgpu"` keeps observations on the
/// engine's device (the summary says so), and `eval` of that run works.
#[test]
fn the_cli_trains_on_the_shared_device() {
    if let Err(e) = paramix::GpuContext::from_env() {
        crate::common::no_adapter(crate::test_name!(), "whole test", &e.to_string());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (out, cfg) = (dir.path().join("run"), dir.path().join("ppo.toml"));
    std::fs::write(
        &cfg,
        "device = \"wgpu\"\nrunner = \"wgpu\"\nsteps_per_env = 8\n",
    )
    .unwrap();
    let (out_s, cfg_s) = (out.to_str().unwrap(), cfg.to_str().unwrap());
    let st = paramix(&[
        "train", "--env", "pendulum", "--envs", "32", "--steps", "512", "--json", "--config",
        cfg_s, "--out", out_s,
    ]);
    assert!(st.status.success(), "{}", stderr(&st));
    let summary = json_line(&st);
    assert_eq!(summary["shared_device"], true, "{summary}");
    assert_eq!(summary["device"], "wgpu");
    let ev = paramix(&["eval", "--episodes", "4", "--json", "--policy", out_s]);
    assert!(ev.status.success(), "{}", stderr(&ev));
    let s = json_line(&ev);
    assert_eq!(s["episodes"], 4);
    assert!(s["mean_return"].as_f64().unwrap().is_finite());
}

/// A batch on an engine-only context cannot be shared with burn: a clear error that says
/// how to open one that can, or to turn sharing off.
#[test]
fn an_engine_only_context_is_refused_with_the_way_out() {
    let ctx = match paramix::GpuContext::new(&paramix::AdapterChoice::Auto) {
        Ok(ctx) => ctx,
        Err(e) => {
            crate::common::no_adapter(crate::test_name!(), "whole test", &e.to_string());
            return;
        }
    };
    let cfg = config(true);
    let env = train::make_env(&cfg, cfg.num_envs, true, Some(&ctx)).unwrap();
    let e = train::Learner::with_env(cfg, env)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("DeviceFeatures::Shared") && e.contains("share_device"),
        "{e}"
    );
}
