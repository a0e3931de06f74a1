//! Tables, figures and the markdown report of the FTC study, regenerated from the saved
//! results alone (`paramix experiment ftc --report-only DIR`): no number is typed by hand.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

use super::ftc::{EpisodeRow, SummaryRow};
use super::{FtcResults, TrainingRecord};
use crate::error::Result;
use crate::report::plot::{
    box_plot, distinct, line_chart, line_panels, tick, Panel, Scale, Series, SeriesLabelPosition,
};
use crate::report::write_atomic;

fn rows<'a>(r: &'a FtcResults, family: &str, noise: bool, controller: &str) -> Vec<&'a SummaryRow> {
    let mut v: Vec<&SummaryRow> = r
        .summary
        .iter()
        .filter(|s| {
            (s.family == family || (family == "single" && s.family == "none"))
                && (s.noise > 0.0) == noise
                && s.controller == controller
        })
        .collect();
    v.sort_by(|a, b| a.fault.total_cmp(&b.fault));
    v
}

fn controllers(r: &FtcResults) -> Vec<String> {
    let mut c: Vec<String> = Vec::new();
    for s in &r.summary {
        if !c.contains(&s.controller) {
            c.push(s.controller.clone());
        }
    }
    c
}

/// Writes every figure and `report.md` into `dir`; returns the report text.
pub fn regenerate(dir: &Path, episodes: &[EpisodeRow], r: &FtcResults) -> Result<String> {
    let fig = dir.join("figures");
    let ctrls = controllers(r);
    // Tracking error vs fault size, per family.
    for (family, title) in [
        ("single", "Motor 3 fault"),
        ("dual", "Motors 5/6: motor 5 at 4×, motor 6 swept"),
    ] {
        let mut series = Vec::new();
        for c in &ctrls {
            for noise in [false, true] {
                if c == "nominal" && noise {
                    continue; // the nominal controller does not read R̂
                }
                let pts: Vec<(f64, f64)> = rows(r, family, noise, c)
                    .iter()
                    .map(|s| (s.fault as f64, s.mean_tracking_error))
                    .collect();
                if !pts.is_empty() {
                    let name = if noise {
                        format!("{c}, noisy R̂ (σ = 0.5·R0)")
                    } else {
                        c.clone()
                    };
                    series.push(Series::new(name, pts));
                }
            }
        }
        line_chart(
            &fig.join(format!("tracking_vs_fault_{family}")),
            &format!("{title}: mean tracking error over 20 s"),
            "fault size (× R0)",
            "mean tracking error (m)",
            &series,
        )?;
    }
    // x(t), y(t) nominal vs learned, and with the faults that appear mid-flight.
    let mut traj_conds: Vec<&str> = super::TRAJECTORY_CONDITIONS.to_vec();
    for row in r.summary.iter().filter(|s| s.family == "onset") {
        if !traj_conds.contains(&row.condition.as_str()) {
            traj_conds.push(&row.condition);
        }
    }
    for cond in traj_conds {
        let mut series = Vec::new();
        for t in r.trajectories.iter().filter(|t| t.condition == cond) {
            let pts = |v: &[f32]| {
                t.t.iter()
                    .zip(v)
                    .map(|(a, b)| (*a as f64, *b as f64))
                    .collect::<Vec<_>>()
            };
            series.push(Series::new(format!("x, {}", t.controller), pts(&t.x)));
            series.push(Series::new(format!("y, {}", t.controller), pts(&t.y)));
        }
        if let Some(t) = r.trajectories.iter().find(|t| t.condition == cond) {
            let target = Series {
                dashed: true,
                ..Series::new(
                    "target x = y = 5 m",
                    vec![(0.0, 5.0), (*t.t.last().unwrap_or(&20.0) as f64, 5.0)],
                )
            };
            series.push(target);
        }
        if !series.is_empty() {
            line_chart(
                &fig.join(format!("trajectory_{cond}")),
                &format!("x(t), y(t): {cond}"),
                "t (s)",
                "position (m)",
                &series,
            )?;
        }
    }
    // Box plots over the evaluation episodes.
    for cond in [
        "motor3_8x",
        "motor3_8x_noisy",
        "dual_4x_8x",
        "dual_4x_8x_noisy",
    ] {
        let groups: Vec<(String, Vec<f64>)> = ctrls
            .iter()
            .map(|c| {
                (
                    c.clone(),
                    episodes
                        .iter()
                        .filter(|e| e.condition == cond && &e.controller == c)
                        .map(|e| e.tracking_error as f64)
                        .collect(),
                )
            })
            .filter(|(_, v): &(String, Vec<f64>)| !v.is_empty())
            .collect();
        if !groups.is_empty() {
            box_plot(
                &fig.join(format!("box_{cond}")),
                &format!(
                    "Tracking error over {} episodes: {cond}",
                    r.episodes_per_condition
                ),
                "mean tracking error (m)",
                &groups,
            )?;
        }
    }
    // Learning curves: runs of very different lengths, so env steps on a log axis, and the
    // same returns against wall time.
    if !r.training.is_empty() {
        let [steps, wall] = learning_panels(&r.training);
        line_panels(
            &fig.join("learning_curves"),
            "Learning curves",
            &[steps, wall],
        )?;
    }
    let text = report_text(r, episodes);
    write_atomic(&dir.join("report.md"), text.as_bytes())?;
    Ok(text)
}

/// Mean episodic return per update against env steps (log axis) and against wall time,
/// one line per training run, named by controller, schedule, length and cost.
fn learning_panels(training: &[TrainingRecord]) -> [Panel; 2] {
    let line = |t: &TrainingRecord, x: &dyn Fn(&(u64, f64, f64)) -> f64| {
        let schedule = t.schedule.split([':', ' ']).next().unwrap_or_default();
        Series::new(
            format!(
                "{}, {schedule}: {} steps, {} s",
                t.controller,
                tick(t.env_steps as f64),
                tick((t.wall_seconds * 10.0).round() / 10.0)
            ),
            t.curve.iter().map(|c| (x(c), c.2)).collect(),
        )
    };
    let steps = Panel {
        x_scale: Scale::Log,
        legend: None,
        ..Panel::new(
            "env steps (10 ms control periods, log scale)",
            "mean episodic return",
            training.iter().map(|t| line(t, &|c| c.0 as f64)).collect(),
        )
    };
    // Lower right: where rising returns leave room.
    let wall = Panel {
        legend: Some(SeriesLabelPosition::LowerRight),
        ..Panel::new(
            "wall time (s)",
            "mean episodic return",
            training.iter().map(|t| line(t, &|c| c.1)).collect(),
        )
    };
    [steps, wall]
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.2} s"))
        .unwrap_or_else(|| "never".into())
}

/// How many different tracking errors the episodes of `row`'s condition, controller and
/// estimator gave.
fn distinct_outcomes(episodes: &[EpisodeRow], row: &SummaryRow) -> usize {
    let errors: Vec<f64> = episodes
        .iter()
        .filter(|e| {
            e.condition == row.condition
                && e.controller == row.controller
                && e.estimator == row.estimator
        })
        .map(|e| e.tracking_error as f64)
        .collect();
    distinct(&errors)
}

fn report_text(r: &FtcResults, episodes: &[EpisodeRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Fault-tolerant octorotor control: results\n");
    let _ = writeln!(
        s,
        "{} evaluation episodes per condition, seeds from {}, adapter {}, {} mode. Evaluation took {:.1} s. \
         Generated from `results.json` and `episodes.csv` by `paramix experiment ftc --report-only`.\n",
        r.episodes_per_condition,
        r.seed,
        r.adapter,
        if r.quick { "quick" } else { "full" },
        r.eval_wall_seconds
    );
    if !r.training.is_empty() {
        let _ = writeln!(
            s,
            "## Training\n\nEnv steps are 10 ms control periods; converged: the mean return of the last three \
             updates moved less than 0.5 % from the three before.\n\n\
             | controller | schedule | env steps | wall time | converged |\n|---|---|---|---|---|"
        );
        for t in &r.training {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.1} s | {} |",
                t.controller,
                t.schedule,
                t.env_steps,
                t.wall_seconds,
                if t.converged { "yes" } else { "no" }
            );
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s, "## Findings\n");
    for line in findings(r) {
        let _ = writeln!(s, "- {line}");
    }
    let _ = writeln!(s, "\n## Per condition\n\nx settling time: |x − x_ref| < 0.1 m from then on (the study's band); 2 % settling: x within ±2 % of the step around its final value (textbook); overshoot beyond the final value, % of the step; distinct: how many different tracking errors the episodes gave — 1 where every episode flew the same (fixed start state and plant, and an R̂ that is exact or not read), so its ± is 0 and its box plot is one line.\n\n| condition | controller | R̂ from | tracking error (m) | distinct | return | x settling time | settled | 2 % settling (s) | overshoot | terminated |\n|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.summary {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.3} ± {:.3} | {} of {} | {:.1} ± {:.1} | {} | {:.0} % | {} | {:.1} % | {:.0} % |",
            row.condition,
            row.controller,
            row.estimator,
            row.mean_tracking_error,
            row.std_tracking_error,
            distinct_outcomes(episodes, row),
            row.episodes,
            row.mean_return,
            row.std_return,
            fmt_opt(row.x_settling_time),
            100.0 * row.settled_fraction,
            fmt_opt(row.x_settle_2pct),
            row.mean_overshoot_pct,
            100.0 * row.terminated_fraction
        );
    }
    let _ = writeln!(s, "\nFigures: `figures/` (PNG and SVG).");
    s
}

/// The study's qualitative claims, each stated as holding or not, with the numbers.
pub fn findings(r: &FtcResults) -> Vec<String> {
    let by: BTreeMap<(String, String), &SummaryRow> = r
        .summary
        .iter()
        .map(|s| ((s.condition.clone(), s.controller.clone()), s))
        .collect();
    let learned: Vec<String> = controllers(r)
        .into_iter()
        .filter(|c| c != "nominal")
        .collect();
    let mut out = Vec::new();
    if learned.is_empty() {
        out.push(
            "Only the nominal controller was evaluated (no learned controller in these results)."
                .into(),
        );
    }
    for c in &learned {
        let large: Vec<(&SummaryRow, &SummaryRow)> = r
            .summary
            .iter()
            .filter(|s| {
                s.controller == "nominal"
                    && s.family == "single"
                    && s.noise == 0.0
                    && s.fault > 6.25
            })
            .filter_map(|n| by.get(&(n.condition.clone(), c.clone())).map(|h| (n, *h)))
            .collect();
        let better = large
            .iter()
            .filter(|(n, h)| h.mean_tracking_error <= n.mean_tracking_error)
            .count();
        out.push(format!(
            "{c} ≤ nominal tracking error at large motor-3 faults (> 6.25×): {better} of {} sweep points ({}).",
            large.len(),
            if better == large.len() && !large.is_empty() { "holds" } else { "does not fully hold" }
        ));
        let noisy: Vec<(&SummaryRow, &SummaryRow)> = r
            .summary
            .iter()
            .filter(|s| {
                s.controller == "nominal" && s.family == "single" && s.noise == 0.0 && s.fault > 1.0
            })
            .filter_map(|n| {
                by.get(&(format!("{}_noisy", n.condition), c.clone()))
                    .map(|h| (n, *h))
            })
            .collect();
        let robust = noisy
            .iter()
            .filter(|(n, h)| h.mean_tracking_error <= n.mean_tracking_error)
            .count();
        out.push(format!(
            "Robustness: with R̂ ~ Normal(R, 0.5·R0), {c} ≤ nominal at {robust} of {} motor-3 fault sizes.",
            noisy.len()
        ));
        for cond in ["motor3_7.17x", "motor3_8x"] {
            if let (Some(n), Some(h)) = (
                by.get(&(cond.to_string(), "nominal".to_string())),
                by.get(&(cond.to_string(), c.clone())),
            ) {
                let faster = match (h.x_settling_time, n.x_settling_time) {
                    (Some(a), Some(b)) => a < b,
                    (Some(_), None) => true,
                    _ => false,
                };
                out.push(format!(
                    "x convergence at {cond}: {c} settles {} vs nominal {} ({}); tracking error {:.3} vs {:.3} m.",
                    fmt_opt(h.x_settling_time),
                    fmt_opt(n.x_settling_time),
                    if faster { "faster: holds" } else { "not faster: does not hold" },
                    h.mean_tracking_error,
                    n.mean_tracking_error
                ));
                let faster2 = match (h.x_settle_2pct, n.x_settle_2pct) {
                    (Some(a), Some(b)) => a < b,
                    (Some(_), None) => true,
                    _ => false,
                };
                out.push(format!(
                    "Textbook settling at {cond} (x within ±2 % of the step around its final value): {c} {} vs nominal {} ({}); overshoot {:.1} % vs {:.1} % of the step; the 0.1 m band around the reference is met in {:.0} % vs {:.0} % of episodes.",
                    fmt_opt(h.x_settle_2pct),
                    fmt_opt(n.x_settle_2pct),
                    if faster2 { "faster: holds" } else { "not faster: does not hold" },
                    h.mean_overshoot_pct,
                    n.mean_overshoot_pct,
                    100.0 * h.settled_fraction,
                    100.0 * n.settled_fraction
                ));
            }
        }
    }
    let mut onsets: Vec<&str> = Vec::new();
    for row in r.summary.iter().filter(|s| s.family == "onset") {
        if !onsets.contains(&row.condition.as_str()) {
            onsets.push(&row.condition);
        }
    }
    for cond in onsets {
        let rows: Vec<&SummaryRow> = r.summary.iter().filter(|s| s.condition == cond).collect();
        let parts: Vec<String> = rows
            .iter()
            .map(|s| {
                format!(
                    "{} ({}) {:.3} m, settles {}",
                    s.controller,
                    s.estimator,
                    s.mean_tracking_error,
                    fmt_opt(s.x_settle_2pct)
                )
            })
            .collect();
        let mut ctrls: Vec<&str> = Vec::new();
        for s in rows.iter().filter(|s| s.controller != "nominal") {
            if !ctrls.contains(&s.controller.as_str()) {
                ctrls.push(&s.controller);
            }
        }
        let mut verdict = String::new();
        for c in ctrls {
            let pick = |e: &str| {
                rows.iter()
                    .find(|s| s.controller == c && s.estimator == e)
                    .map(|s| s.mean_tracking_error)
            };
            if let (Some(u), Some(o)) = (pick("ukf"), pick("oracle")) {
                verdict.push_str(&format!(
                    "; the UKF-fed {c} is {} the oracle-fed one ({:+.1} %)",
                    if u <= 1.05 * o {
                        "within 5 % of"
                    } else {
                        "more than 5 % worse than"
                    },
                    100.0 * (u - o) / o
                ));
            }
        }
        out.push(format!(
            "Fault appearing mid-flight, {cond}: {}{verdict}.",
            parts.join("; ")
        ));
    }
    out.extend(blend_findings(r));
    for t in &r.training {
        if t.schedule.contains("uniform") {
            out.push(format!(
                "Training with uniformly random fault sizes from the start {} (the study reports it did not).",
                if t.converged { "converged" } else { "did not converge" }
            ));
        }
    }
    out
}

/// The blended controller's verdicts: at or below the nominal gains at every fault size
/// (healthy included; motor-3 and dual sweeps, exact R̂) and every mid-flight fault (each
/// estimator), and at or below each single hybrid agent at large faults.
pub fn blend_findings(r: &FtcResults) -> Vec<String> {
    let mut out = Vec::new();
    let find = |cond: &str, ctrl: &str, est: Option<&str>| {
        r.summary.iter().find(|s| {
            s.condition == cond && s.controller == ctrl && est.is_none_or(|e| s.estimator == e)
        })
    };
    let blend: Vec<&SummaryRow> = r
        .summary
        .iter()
        .filter(|s| s.controller == "blend")
        .collect();
    if blend.is_empty() {
        return out;
    }
    // Fault sizes: healthy, the motor-3 and the dual sweeps, R̂ exact.
    let mut worse: Vec<String> = Vec::new();
    let mut sizes = 0;
    for b in blend
        .iter()
        .filter(|s| s.noise == 0.0 && matches!(s.family.as_str(), "none" | "single" | "dual"))
    {
        if let Some(n) = find(&b.condition, "nominal", None) {
            sizes += 1;
            if b.mean_tracking_error > n.mean_tracking_error {
                worse.push(format!(
                    "{} ({:.3} vs {:.3} m)",
                    b.condition, b.mean_tracking_error, n.mean_tracking_error
                ));
            }
        }
    }
    let mut onset_worse: Vec<String> = Vec::new();
    let mut onsets = 0;
    for b in blend.iter().filter(|s| s.family == "onset") {
        if let Some(n) = find(&b.condition, "nominal", None) {
            onsets += 1;
            if b.mean_tracking_error > n.mean_tracking_error {
                onset_worse.push(format!(
                    "{} with {} ({:.3} vs {:.3} m)",
                    b.condition, b.estimator, b.mean_tracking_error, n.mean_tracking_error
                ));
            }
        }
    }
    let holds = worse.is_empty() && onset_worse.is_empty() && sizes > 0;
    let mut detail = format!(
        "{} of {sizes} fault sizes (healthy, motor-3 and dual sweeps, exact R̂), {} of {onsets} mid-flight faults × estimators (oracle, UKF, PF)",
        sizes - worse.len(),
        onsets - onset_worse.len()
    );
    if !worse.is_empty() || !onset_worse.is_empty() {
        let all: Vec<String> = worse.iter().chain(&onset_worse).cloned().collect();
        detail.push_str(&format!("; above nominal at {}", all.join(", ")));
    }
    out.push(format!(
        "blend ≤ nominal at every fault size and every mid-flight fault: {holds} — {detail}."
    ));
    for h in ["hybrid_episode", "hybrid_scheduled"] {
        let large: Vec<(&&SummaryRow, &SummaryRow)> = blend
            .iter()
            .filter(|s| {
                s.noise == 0.0 && matches!(s.family.as_str(), "single" | "dual") && s.fault > 6.25
            })
            .filter_map(|b| find(&b.condition, h, None).map(|x| (b, x)))
            .collect();
        if large.is_empty() {
            continue;
        }
        let at_or_below = large
            .iter()
            .filter(|(b, x)| b.mean_tracking_error <= x.mean_tracking_error)
            .count();
        out.push(format!(
            "blend ≤ {h} at large faults (> 6.25×, motor-3 and dual sweeps, exact R̂): {} — {at_or_below} of {} sweep points.",
            at_or_below == large.len(),
            large.len()
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::ftc::{summarise, Condition};

    fn episode(cond: &Condition, controller: &str, i: usize, error: f32) -> EpisodeRow {
        EpisodeRow {
            condition: cond.name.clone(),
            controller: controller.into(),
            episode: i,
            seed: i as u64,
            tracking_error: error,
            ret: 1000.0,
            x_settling_time: None,
            terminated: false,
            gains: [1.0; 4],
            estimator: if controller == "nominal" {
                "none"
            } else {
                "oracle"
            }
            .into(),
            x_settle_2pct: Some(9.0),
            x_overshoot_pct: 0.0,
        }
    }

    /// Identical episodes are reported as one distinct outcome, in the table and on the box
    /// plot; episodes that differ are not; the learning curves get a log-step panel and a
    /// wall-time panel.
    #[test]
    fn deterministic_conditions_and_learning_curves_are_labelled() {
        let (clean, noisy) = (Condition::single(8.0, 0.0), Condition::single(8.0, 0.5));
        let mut episodes = Vec::new();
        for i in 0..5 {
            episodes.push(episode(&clean, "nominal", i, 3.657));
            episodes.push(episode(&clean, "hybrid_episode", i, 0.846));
            episodes.push(episode(&noisy, "nominal", i, 3.657));
            episodes.push(episode(&noisy, "hybrid_episode", i, 0.9 + 0.01 * i as f32));
        }
        let mut r = FtcResults {
            episodes_per_condition: 5,
            ..FtcResults::default()
        };
        for cond in [&clean, &noisy] {
            for c in ["nominal", "hybrid_episode"] {
                let rows: Vec<EpisodeRow> = episodes
                    .iter()
                    .filter(|e| e.condition == cond.name && e.controller == c)
                    .cloned()
                    .collect();
                r.summary.push(summarise(cond, &rows));
            }
        }
        let curve = |steps: u64, secs: f64| -> Vec<(u64, f64, f64)> {
            (1..=20)
                .map(|i| {
                    (
                        steps * i / 20,
                        secs * i as f64 / 20.0,
                        1000.0 + 40.0 * i as f64,
                    )
                })
                .collect()
        };
        for (schedule, steps, secs) in [
            ("curriculum: 3×", 20_480_000, 10.9),
            ("uniform", 3_072_000, 13.8),
        ] {
            r.training.push(TrainingRecord {
                controller: "hybrid_episode".into(),
                schedule: schedule.into(),
                env_steps: steps,
                wall_seconds: secs,
                converged: true,
                curve: curve(steps, secs),
            });
        }
        let dir = tempfile::tempdir().unwrap();
        let text = regenerate(dir.path(), &episodes, &r).unwrap();
        let row = |cond: &str, c: &str| {
            text.lines()
                .find(|l| l.starts_with(&format!("| {cond} | {c} |")))
                .unwrap_or_else(|| panic!("no row {cond} {c}: {text}"))
                .to_string()
        };
        assert!(row("motor3_8x", "nominal").contains("| 1 of 5 |"), "{text}");
        assert!(row("motor3_8x", "hybrid_episode").contains("| 1 of 5 |"));
        assert!(row("motor3_8x_noisy", "nominal").contains("| 1 of 5 |"));
        assert!(row("motor3_8x_noisy", "hybrid_episode").contains("| 5 of 5 |"));
        let svg =
            |name: &str| std::fs::read_to_string(dir.path().join("figures").join(name)).unwrap();
        let clean_box = svg("box_motor3_8x.svg");
        assert_eq!(
            clean_box.matches("1 distinct of 5").count(),
            2,
            "{clean_box}"
        );
        let noisy_box = svg("box_motor3_8x_noisy.svg");
        assert_eq!(
            noisy_box.matches("1 distinct of 5").count(),
            1,
            "{noisy_box}"
        );
        let lc = svg("learning_curves.svg");
        for label in [
            "wall time (s)",
            "env steps (10 ms control periods, log scale)",
            "\n1 M\n",
            "\n10 M\n",
            "hybrid_episode, curriculum: 20.48 M steps, 10.9 s",
            "hybrid_episode, uniform: 3.07 M steps, 13.8 s",
        ] {
            assert!(lc.contains(label), "no {label:?} in {lc}");
        }
        assert!(!lc.contains(".0\n") && !lc.contains("20480000"), "{lc}");
    }
}
