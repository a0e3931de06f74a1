//! The search-parameter model (feature `learn`): it identifies both envs' parameters.

use paramix::app::identify::{identify, IdentifySpec};
use paramix::envs::EnvName;
use paramix::sysid::spm::SpmConfig;
use paramix::sysid::Method;
use paramix::Backend;

fn rmse_at(id: &paramix::app::identify::Identification, k: usize, j: usize) -> f32 {
    let (est, truth) = (&id.runs[0].estimates[k], &id.runs[0].truth[k]);
    let d = est.dim();
    let se: f32 = (0..est.n)
        .map(|e| (est.mean[e * d + j] - truth[e * d + j]).powi(2))
        .sum();
    (se / est.n as f32).sqrt()
}

/// A small SPM on assist: it tells above from below on held-out windows, its search
/// moves every tremor estimate well closer to the truth than where it starts, and the
/// same seed trains the same network and finds the same estimates.
#[test]
fn spm_learns_above_below_and_its_search_closes_in() {
    let spec = |hidden, steps, train_envs| IdentifySpec {
        env: EnvName::Assist,
        methods: vec![Method::Spm],
        envs: 200,
        seconds: 20.0,
        spm: SpmConfig {
            hidden,
            steps,
            train_envs,
            ..SpmConfig::default()
        },
        ..IdentifySpec::default()
    };
    let id = identify(&spec(256, 1200, 500), &Backend::Cpu, false).unwrap();
    let t = &id.runs[0].summary.training.as_ref().unwrap()["result"];
    let acc = t["heldout_accuracy"].as_f64().unwrap();
    assert!(acc > 0.8, "held-out accuracy {acc}: {t}");
    let last = id.runs[0].estimates.len() - 1;
    for j in 2..5 {
        let (start, end) = (rmse_at(&id, 0, j), rmse_at(&id, last, j));
        eprintln!(
            "tremor{}: RMSE {start} at the start, {end} at the end",
            j - 1
        );
        assert!(end < 0.7 * start, "tremor{}: RMSE {start} → {end}", j - 1);
    }
    let small = spec(32, 40, 50);
    let (a, b) = (
        identify(&small, &Backend::Cpu, false).unwrap(),
        identify(&small, &Backend::Cpu, false).unwrap(),
    );
    assert_eq!(
        a.runs[0].estimates.last().unwrap(),
        b.runs[0].estimates.last().unwrap()
    );
}
