//! Tables, figures and the markdown report of the blending study, regenerated from the saved
//! results alone (`paramix experiment blend --report-only`): no number is typed by hand.

use std::fmt::Write;
use std::path::Path;

use super::blend::{BlendResults, EpisodeRow, SummaryRow, TrainedRun, CONDITIONS};
use crate::error::Result;
use crate::report::plot::{box_plot, line_panels, Panel, Scale, Series};
use crate::report::write_atomic;

/// The study's values (`docs/envs/assist.md` §6): mean scratches and success share for
/// tremor, weakness, limits, general.
const STUDY: [(&str, [(f64, f64); 4]); 4] = [
    (
        "blend_true",
        [(15.0, 33.0), (19.0, 43.0), (11.2, 17.0), (9.0, 11.0)],
    ),
    (
        "blend_ukf",
        [(18.1, 40.0), (18.1, 37.0), (8.1, 9.0), (8.7, 11.0)],
    ),
    (
        "blend_spm",
        [(6.3, 4.0), (10.4, 13.0), (5.7, 2.0), (5.3, 2.0)],
    ),
    (
        "domain_randomization",
        [(1.0, 0.0), (1.1, 0.0), (1.6, 0.0), (1.3, 0.0)],
    ),
];
const STUDY_ORDER: [&str; 4] = ["tremor", "weakness", "limits", "general"];

fn settings(r: &BlendResults) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for s in &r.summary {
        if !v.contains(&s.setting) {
            v.push(s.setting.clone());
        }
    }
    v
}

fn methods(r: &BlendResults, setting: &str) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for s in r.summary.iter().filter(|s| s.setting == setting) {
        if !v.contains(&s.method) {
            v.push(s.method.clone());
        }
    }
    v
}

fn row<'a>(r: &'a BlendResults, setting: &str, cond: &str, method: &str) -> Option<&'a SummaryRow> {
    r.summary
        .iter()
        .find(|s| s.setting == setting && s.condition == cond && s.method == method)
}

fn mean(r: &BlendResults, setting: &str, cond: &str, method: &str) -> Option<f64> {
    row(r, setting, cond, method).map(|s| s.mean_scratches)
}

/// The blending pipeline's curve (each sub-policy's run, then the mixer's, laid end to end
/// in env steps and wall time) and a domain-randomisation run's, for the setting.
fn curves(training: &[TrainedRun], setting: &str) -> Vec<(String, Vec<(u64, f64, f64, f64)>)> {
    let runs: Vec<&TrainedRun> = training.iter().filter(|t| t.setting == setting).collect();
    let mut out = Vec::new();
    let (mut steps0, mut secs0) = (0u64, 0f64);
    for t in runs.iter().filter(|t| t.role == "sub-policy") {
        let pts = t
            .curve
            .iter()
            .map(|&(s, w, r, k)| (s + steps0, w + secs0, r, k))
            .collect();
        out.push((format!("{} (own impairment)", t.name), pts));
        steps0 += t.env_steps;
        secs0 += t.wall_seconds;
    }
    if let Some(m) = runs.iter().find(|t| t.name == "mixer") {
        let pts = m
            .curve
            .iter()
            .map(|&(s, w, r, k)| (s + steps0, w + secs0, r, k))
            .collect();
        out.push(("mixer (general, after the sub-policies)".into(), pts));
    }
    if let Some(d) = runs.iter().find(|t| t.name == "domain_randomization") {
        out.push(("domain randomization (general)".into(), d.curve.clone()));
    }
    out
}

/// A method's label under its box (the full names overlap at eleven boxes).
fn short(method: &str) -> &str {
    match method {
        "blend_true" => "blend ξ",
        "blend_noisy" => "blend noisy",
        "blend_ukf" => "blend UKF",
        "blend_spm" => "blend SPM",
        "blend_true_long" => "blend ξ long",
        "domain_randomization" => "DR",
        "domain_randomization_mixer_budget" => "DR mixer",
        "sub_weakness" => "weakness",
        "sub_limits" => "limits",
        "sub_tremor" => "tremor",
        m => m,
    }
}

/// Writes every figure and `report.md` into `dir`; returns the report text.
pub fn regenerate(dir: &Path, episodes: &[EpisodeRow], r: &BlendResults) -> Result<String> {
    let fig = dir.join("figures");
    for setting in settings(r) {
        for cond in CONDITIONS {
            let groups: Vec<(String, Vec<f64>)> = methods(r, &setting)
                .into_iter()
                .map(|m| {
                    let label = short(&m).to_string();
                    let v = episodes
                        .iter()
                        .filter(|e| {
                            e.setting == setting && e.condition == cond.as_str() && e.method == m
                        })
                        .map(|e| e.scratches)
                        .collect();
                    (label, v)
                })
                .collect();
            box_plot(
                &fig.join(format!("scratches_{setting}_{}", cond.as_str())),
                &format!("Scratches per episode, {} ({setting})", cond.as_str()),
                "scratches",
                &groups,
            )?;
        }
        let c = curves(&r.training, &setting);
        let series = |f: &dyn Fn(&(u64, f64, f64, f64)) -> (f64, f64)| -> Vec<Series> {
            c.iter()
                .map(|(name, pts)| {
                    let p = pts.iter().map(f).filter(|p| p.1.is_finite()).collect();
                    Series::new(name.clone(), p)
                })
                .collect()
        };
        let mut by_steps = Panel::new(
            "env steps",
            "mean episodic return",
            series(&|p| (p.0 as f64, p.2)),
        );
        by_steps.x_scale = Scale::Linear;
        let scratches = Panel {
            legend: None,
            ..Panel::new(
                "env steps",
                "scratches per training episode",
                series(&|p| (p.0 as f64, p.3)),
            )
        };
        let wall = Panel {
            legend: None,
            ..Panel::new(
                "training wall time, s",
                "mean episodic return",
                series(&|p| (p.1, p.2)),
            )
        };
        line_panels(
            &fig.join(format!("sample_efficiency_{setting}")),
            &format!("Blending pipeline vs domain randomization ({setting})"),
            &[by_steps, scratches, wall],
        )?;
        let panels: Vec<Panel> = r
            .weights
            .iter()
            .filter(|w| w.setting == setting)
            .enumerate()
            .map(|(i, w)| {
                let s = w
                    .weights
                    .iter()
                    .map(|(n, ys)| {
                        Series::new(
                            n.clone(),
                            w.values.iter().copied().zip(ys.iter().copied()).collect(),
                        )
                    })
                    .collect();
                let x = if w.axis == "tremor" {
                    "tremor amplitude on every joint, deg".to_string()
                } else {
                    w.axis.clone()
                };
                Panel {
                    legend: (i == 0)
                        .then_some(crate::report::plot::SeriesLabelPosition::UpperRight),
                    ..Panel::new(x, "mixer weight w", s)
                }
            })
            .collect();
        if !panels.is_empty() {
            line_panels(
                &fig.join(format!("mixer_weights_{setting}")),
                &format!("Mixer weights vs ξ, the other parameters unimpaired ({setting})"),
                &panels,
            )?;
        }
    }
    let text = report_text(r);
    write_atomic(&dir.join("report.md"), text.as_bytes())?;
    Ok(text)
}

fn cell(s: Option<&SummaryRow>) -> String {
    s.map(|s| {
        format!(
            "{:.1} ± {:.1} ({:.0} %)",
            s.mean_scratches,
            s.std_scratches,
            100.0 * s.success_rate
        )
    })
    .unwrap_or_else(|| "–".into())
}

fn report_text(r: &BlendResults) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Policy blending vs domain randomization (assist env)\n"
    );
    let _ = writeln!(
        t,
        "Adapter: {}. Whole run {:.0} s (evaluation {:.0} s{}). Regenerate with `paramix experiment blend --report-only --out DIR`.\n",
        r.adapter,
        r.wall_seconds,
        r.eval_wall_seconds,
        r.spm_training_seconds
            .map(|s| format!(", SPM training {s:.0} s"))
            .unwrap_or_default()
    );
    let episodes = r.summary.first().map(|s| s.episodes).unwrap_or(0);
    for setting in settings(r) {
        let _ = writeln!(
            t,
            "## {setting}: scratches per episode, mean ± sd (success ≥ 25), {episodes} episodes per cell\n"
        );
        let _ = writeln!(
            t,
            "| method | env steps | train s | general | limits | tremor | weakness |"
        );
        let _ = writeln!(t, "|---|---|---|---|---|---|---|");
        for m in methods(r, &setting) {
            let any = row(r, &setting, "general", &m);
            let _ = write!(
                t,
                "| {m} | {} | {:.0} |",
                any.map(|s| s.env_steps).unwrap_or(0),
                any.map(|s| s.train_seconds).unwrap_or(0.0)
            );
            for c in CONDITIONS {
                let _ = write!(t, " {} |", cell(row(r, &setting, c.as_str(), &m)));
            }
            let _ = writeln!(t);
        }
        let _ = writeln!(t);
    }
    let _ = writeln!(t, "## Findings\n");
    for f in findings(r) {
        let _ = writeln!(t, "- {f}");
    }
    let _ = writeln!(
        t,
        "\n## The study's values (its PyBullet simulator; orientation only)\n\n| method | {} |\n|---|---|---|---|---|",
        STUDY_ORDER.join(" | ")
    );
    for (m, vals) in STUDY {
        let cells: Vec<String> = vals.iter().map(|(s, p)| format!("{s} ({p} %)")).collect();
        let _ = writeln!(t, "| {m} | {} |", cells.join(" | "));
    }
    let _ = writeln!(t, "\n## Training runs\n\n| setting | run | role | env steps | wall s |\n|---|---|---|---|---|");
    for tr in &r.training {
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {:.1} |",
            tr.setting, tr.name, tr.role, tr.env_steps, tr.wall_seconds
        );
    }
    t
}

fn verdict(holds: bool) -> &'static str {
    if holds {
        "holds"
    } else {
        "does not hold"
    }
}

/// "Close": within 10 % of the reference's mean scratches, or within one scratch.
fn close(a: f64, reference: f64) -> bool {
    (a - reference).abs() <= (0.1 * reference.abs()).max(1.0)
}

/// Each of the study's findings, stated as holding or not here, with numbers.
pub fn findings(r: &BlendResults) -> Vec<String> {
    let mut out = Vec::new();
    let Some(setting) = settings(r).into_iter().next() else {
        return out;
    };
    let s = setting.as_str();
    let conds: Vec<&str> = CONDITIONS.iter().map(|c| c.as_str()).collect();
    let per = |m: &str| -> Vec<Option<f64>> { conds.iter().map(|c| mean(r, s, c, m)).collect() };
    let fmt = |v: &[Option<f64>]| -> String {
        conds
            .iter()
            .zip(v)
            .map(|(c, x)| format!("{c} {}", x.map(|x| format!("{x:.1}")).unwrap_or("–".into())))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let (bt, dr) = (per("blend_true"), per("domain_randomization"));
    let beats = bt
        .iter()
        .zip(&dr)
        .all(|(a, b)| matches!((a, b), (Some(a), Some(b)) if a > b));
    out.push(format!(
        "Blending with the true ξ beats domain randomization (same total budget) in scratches at every condition: {} (blend: {}; DR: {}).",
        verdict(beats),
        fmt(&bt),
        fmt(&dr)
    ));
    let ukf = per("blend_ukf");
    if ukf.iter().any(|x| x.is_some()) {
        let near = bt
            .iter()
            .zip(&ukf)
            .all(|(a, b)| matches!((a, b), (Some(a), Some(b)) if close(*b, *a)));
        out.push(format!(
            "The UKF-fed blend is close to the true-ξ blend (within 10 % or one scratch at every condition): {} (UKF: {}).",
            verdict(near),
            fmt(&ukf)
        ));
        let spm = per("blend_spm");
        let between = (0..conds.len()).all(|i| match (bt[i], ukf[i], spm[i], dr[i]) {
            (Some(a), Some(u), Some(p), Some(d)) => p <= a.max(u) + 1e-9 && p >= d - 1e-9,
            _ => false,
        });
        out.push(format!(
            "The SPM-fed blend lies between the filtered blends and domain randomization at every condition: {} (SPM: {}).",
            verdict(between),
            fmt(&spm)
        ));
    }
    let budget = |m: &str| row(r, s, "general", m).map(|x| x.env_steps).unwrap_or(0);
    let (g_bt, g_dr, g_drm) = (
        mean(r, s, "general", "blend_true"),
        mean(r, s, "general", "domain_randomization"),
        mean(r, s, "general", "domain_randomization_mixer_budget"),
    );
    if let (Some(a), Some(b), Some(c)) = (g_bt, g_dr, g_drm) {
        out.push(format!(
            "Blending is more sample-efficient (general condition, scratches per episode at equal env steps): {} — the blend pipeline ({} steps) {a:.1}, domain randomization at the same {} steps {b:.1}, at the mixer's {} steps alone {c:.1}.",
            verdict(a > b),
            budget("blend_true"),
            budget("domain_randomization"),
            budget("domain_randomization_mixer_budget")
        ));
    }
    for imp in ["weakness", "limits", "tremor"] {
        let own = mean(r, s, imp, &format!("sub_{imp}"));
        let others: Vec<(String, f64)> = ["weakness", "limits", "tremor"]
            .iter()
            .filter(|o| **o != imp)
            .filter_map(|o| mean(r, s, imp, &format!("sub_{o}")).map(|v| (format!("sub_{o}"), v)))
            .collect();
        if let Some(own) = own {
            let best = others.iter().all(|(_, v)| own > *v);
            let list: Vec<String> = others.iter().map(|(n, v)| format!("{n} {v:.1}")).collect();
            out.push(format!(
                "sub_{imp} beats the other sub-policies on {imp}: {} ({own:.1} vs {}).",
                verdict(best),
                list.join(", ")
            ));
        }
    }
    out.iter_mut()
        .for_each(|l| l.insert_str(0, &format!("[{s}] ")));
    out
}
