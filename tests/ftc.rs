//! The FTC study end to end at a tiny size: results, figures, and a report that is
//! regenerated identically from the saved results alone.

use paramix::experiments::{self, ftc, ftc_report, FtcOptions};
use paramix::Backend;

#[test]
fn the_tiny_study_saves_results_figures_and_a_regenerable_report() {
    let dir = tempfile::tempdir().unwrap();
    let backend = match crate::gpu_part!() {
        Some(ctx) => Backend::Wgpu(ctx),
        None => Backend::Cpu,
    };
    let opts = FtcOptions::tiny();
    let results = experiments::run_ftc(&backend, &opts, dir.path(), &|_, _, _| {}).unwrap();
    let controllers: std::collections::BTreeSet<&str> = results
        .summary
        .iter()
        .map(|s| s.controller.as_str())
        .collect();
    // nominal; with the learner hybrid_episode, hybrid_scheduled and blend.
    let expected_controllers = if cfg!(feature = "learn") { 4 } else { 1 };
    assert_eq!(controllers.len(), expected_controllers, "{controllers:?}");
    // Mid-flight faults: nominal once, the scheduled controller and the blend with oracle,
    // UKF and PF.
    let onset_rows = ftc::onset_conditions().len() * if cfg!(feature = "learn") { 7 } else { 1 };
    assert_eq!(
        results.summary.len(),
        ftc::conditions(true).len() * expected_controllers + onset_rows
    );
    let onset: Vec<_> = results
        .summary
        .iter()
        .filter(|s| s.family == "onset")
        .collect();
    assert_eq!(onset.len(), onset_rows);
    let nominal_at5 = onset
        .iter()
        .find(|s| s.condition == "motor3_8x_at5s" && s.controller == "nominal")
        .unwrap();
    let nominal_8x_from0 = results
        .summary
        .iter()
        .find(|s| s.condition == "motor3_8x" && s.controller == "nominal")
        .unwrap();
    // The same fault for 15 s instead of 20 s costs less tracking, but it costs some.
    assert!(nominal_at5.mean_tracking_error < nominal_8x_from0.mean_tracking_error);
    assert!(nominal_at5.x_settle_2pct.unwrap() > 5.0, "{nominal_at5:?}");
    if cfg!(feature = "learn") {
        for est in ["oracle", "ukf", "pf"] {
            for c in ["hybrid_scheduled", "blend"] {
                assert!(
                    onset
                        .iter()
                        .any(|s| s.controller == c && s.estimator == est),
                    "no {c} row fed by {est}"
                );
            }
        }
    }
    assert!(results.summary.iter().all(|s| s.episodes == opts.episodes));
    #[cfg(feature = "learn")]
    {
        // Three hybrid runs; the blend's fixed-fault sub-policies and its mixer.
        assert_eq!(
            results.training.len(),
            3 + paramix::experiments::ftc_blend::sub_faults().len() + 1
        );
        let blend_rows = results
            .summary
            .iter()
            .filter(|s| s.controller == "blend")
            .count();
        assert_eq!(
            blend_rows,
            ftc::conditions(true).len() + 3 * ftc::onset_conditions().len()
        );
        assert!(results
            .training
            .iter()
            .all(|t| t.env_steps > 0 && t.wall_seconds > 0.0 && !t.curve.is_empty()));
    }
    // summary.json rows carry the documented keys.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    let row = &json.as_array().unwrap()[0];
    for key in [
        "condition",
        "controller",
        "mean_tracking_error",
        "std_tracking_error",
        "mean_return",
        "episodes",
        "x_settling_time",
        "estimator",
        "x_settle_2pct",
        "mean_overshoot_pct",
    ] {
        assert!(row.get(key).is_some(), "summary row lacks {key}: {row}");
    }
    let nominal_8x = results
        .summary
        .iter()
        .find(|s| s.condition == "motor3_8x" && s.controller == "nominal")
        .unwrap();
    let nominal_none = results
        .summary
        .iter()
        .find(|s| s.condition == "none" && s.controller == "nominal")
        .unwrap();
    assert!(nominal_8x.mean_tracking_error > nominal_none.mean_tracking_error + 1.0);
    for fig in [
        "tracking_vs_fault_single.png",
        "tracking_vs_fault_dual.svg",
        "trajectory_motor3_7.17x.png",
        "trajectory_motor3_8x_at5s.png",
        "box_motor3_8x.png",
    ] {
        assert!(
            dir.path().join("figures").join(fig).exists(),
            "missing {fig}"
        );
    }
    let report = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    assert!(
        report.contains("## Findings") && report.contains("motor3_8x_noisy"),
        "{report}"
    );
    if cfg!(feature = "learn") {
        let line = ftc_report::findings(&results)
            .into_iter()
            .find(|l| {
                l.starts_with("blend ≤ nominal at every fault size and every mid-flight fault: ")
            })
            .expect("the blend's verdict line");
        assert!(
            line.contains(": true") || line.contains(": false"),
            "{line}"
        );
        assert!(report.contains(&line), "{report}");
    }
    // Every number in the report comes from the saved files: regenerate and compare.
    std::fs::remove_file(dir.path().join("report.md")).unwrap();
    let (episodes, saved) = experiments::load(dir.path()).unwrap();
    assert_eq!(episodes.len(), results.summary.len() * opts.episodes);
    let again = ftc_report::regenerate(dir.path(), &episodes, &saved).unwrap();
    assert_eq!(again, report);
}

/// A study interrupted after its training and half of its evaluations (simulated by
/// removing its final results and every other kept evaluation) is rerun into the same
/// directory: it trains nothing, evaluates only what is missing and ends with the same
/// summary and training records.
#[test]
fn a_rerun_after_an_interruption_skips_what_is_done_and_ends_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let opts = FtcOptions::tiny();
    let whats = std::cell::RefCell::new(Vec::new());
    let log = |what: &str, _: usize, _: usize| whats.borrow_mut().push(what.to_string());
    let first = experiments::run_ftc(&Backend::Cpu, &opts, dir.path(), &log).unwrap();
    let partial = dir.path().join("partial");
    let mut evals: Vec<_> = std::fs::read_dir(&partial)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("eval_")
        })
        .collect();
    evals.sort();
    assert_eq!(
        evals.len(),
        first.summary.len(),
        "one kept file per evaluation"
    );
    let mut removed = 0;
    for p in evals.iter().step_by(2) {
        std::fs::remove_file(p).unwrap();
        removed += 1;
    }
    for f in ["results.json", "episodes.csv", "report.md"] {
        let _ = std::fs::remove_file(dir.path().join(f));
    }
    whats.borrow_mut().clear();
    let again = experiments::run_ftc(&Backend::Cpu, &opts, dir.path(), &log).unwrap();
    let whats = whats.into_inner();
    let trained = whats.iter().filter(|w| w.starts_with("train")).count();
    assert_eq!(trained, 0, "{whats:?}");
    let evaluated = whats
        .iter()
        .filter(|w| !w.starts_with("cached") && !w.starts_with("train"))
        .count();
    assert_eq!(evaluated, removed, "{whats:?}");
    assert_eq!(again.summary, first.summary);
    assert_eq!(again.training, first.training);
    assert_eq!(again.trajectories, first.trajectories);
    // Another adapter trains nothing but evaluates everything again: the kept evaluations
    // are keyed by the adapter, which the results name.
    let other = std::cell::RefCell::new(Vec::new());
    let log = |what: &str, _: usize, _: usize| other.borrow_mut().push(what.to_string());
    let serial = experiments::run_ftc(&Backend::CpuSerial, &opts, dir.path(), &log).unwrap();
    let other = other.into_inner();
    assert!(!other.iter().any(|w| w.starts_with("train")), "{other:?}");
    let evaluated = other
        .iter()
        .filter(|w| !w.starts_with("cached") && !w.starts_with("train"))
        .count();
    assert_eq!(evaluated, first.summary.len(), "{other:?}");
    assert_eq!(serial.adapter, "cpu-serial");
}
