//! Tables, figures and the markdown report of the blending study, regenerated from the saved
//! results alone (`paramix experiment blend --report-only`): no number is typed by hand.
//!
//! Every comparison is made between the two methods' 95 % bootstrap intervals (over
//! training seeds and evaluation episodes): a difference is called only where they
//! separate, and `verdicts.json` lists each comparison's outcome, so that two runs can be
//! compared verdict by verdict.

use std::fmt::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::blend::{
    BlendResults, EpisodeRow, MixerTrain, SummaryRow, TrainedRun, CONDITIONS, SUB_IMPAIRMENTS,
};
use super::bootstrap::{Interval, Verdict};
use crate::blend::MixerKind;
use crate::error::Result;
use crate::report::plot::{box_plot, line_panels, Panel, Scale, Series, SeriesLabelPosition};
use crate::report::{write_atomic, write_json, Csv};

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

/// The training distributions of a setting's rows (general first).
fn dists(r: &BlendResults, setting: &str) -> Vec<MixerTrain> {
    let mut v: Vec<MixerTrain> = r
        .summary
        .iter()
        .filter(|s| s.setting == setting)
        .filter_map(|s| s.mixer_train)
        .collect();
    v.sort();
    v.dedup();
    v
}

/// A block's rows: those trained on `dist`, and those that do not depend on it.
fn in_block(s: &SummaryRow, setting: &str, dist: MixerTrain) -> bool {
    s.setting == setting && s.mixer_train.is_none_or(|d| d == dist)
}

fn methods(r: &BlendResults, setting: &str, dist: MixerTrain) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for s in r.summary.iter().filter(|s| in_block(s, setting, dist)) {
        if !v.contains(&s.method) {
            v.push(s.method.clone());
        }
    }
    v
}

fn mixers(r: &BlendResults, setting: &str, dist: MixerTrain) -> Vec<MixerKind> {
    let mut v: Vec<MixerKind> = r
        .summary
        .iter()
        .filter(|s| s.setting == setting && s.mixer_train == Some(dist))
        .filter(|s| s.method.starts_with("blend_true_") && !s.method.ends_with("_long"))
        .filter_map(|s| s.mixer)
        .collect();
    v.sort();
    v.dedup();
    v
}

fn row<'a>(
    r: &'a BlendResults,
    setting: &str,
    dist: MixerTrain,
    cond: &str,
    method: &str,
) -> Option<&'a SummaryRow> {
    r.summary
        .iter()
        .find(|s| in_block(s, setting, dist) && s.condition == cond && s.method == method)
}

fn interval(s: &SummaryRow) -> Interval {
    Interval {
        low: s.ci_low,
        high: s.ci_high,
    }
}

/// The suffix of a block's figure names: none for the general distribution (the study's).
fn suffix(dist: MixerTrain) -> &'static str {
    match dist {
        MixerTrain::General => "",
        MixerTrain::Mixture => "_mixture",
    }
}

/// The blending pipeline's curves (each sub-policy's run, then each mixer's, laid end to
/// end in env steps and wall time) and the baselines' curves, for training seed 0.
fn curves(
    training: &[TrainedRun],
    setting: &str,
    dist: MixerTrain,
) -> Vec<(String, Vec<(u64, f64, f64, f64)>)> {
    let runs: Vec<&TrainedRun> = training
        .iter()
        .filter(|t| t.setting == setting && t.seed == 0)
        .collect();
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
    for m in runs
        .iter()
        .filter(|t| t.role == "mixer" && t.mixer_train == Some(dist))
    {
        let pts = m
            .curve
            .iter()
            .map(|&(s, w, r, k)| (s + steps0, w + secs0, r, k))
            .collect();
        out.push((format!("{} (after the sub-policies)", m.name), pts));
    }
    for (name, label) in [
        ("domain_randomization", "domain randomization"),
        ("xi_conditioned", "ξ̂-conditioned"),
    ] {
        if let Some(d) = runs
            .iter()
            .find(|t| t.name == name && t.mixer_train == Some(dist))
        {
            out.push((label.into(), d.curve.clone()));
        }
    }
    out
}

/// A method's label under its box.
fn short(method: &str) -> String {
    let m = match method {
        "domain_randomization" => "DR",
        "domain_randomization_mixer_budget" => "DR mixer",
        "oracle_selector" => "oracle sel.",
        "xi_conditioned_true" => "ξ̂-cond.",
        m => m,
    };
    m.trim_start_matches("blend_true_")
        .trim_start_matches("sub_")
        .to_string()
}

/// The methods drawn in a block's box plots: the true-ξ blends, the baselines, the ceiling,
/// the sub-policies and the scripted controller (the estimator-fed rows are in the tables).
fn boxed(method: &str) -> bool {
    (method.starts_with("blend_true_") && !method.ends_with("_long"))
        || matches!(
            method,
            "xi_conditioned_true"
                | "domain_randomization"
                | "domain_randomization_mixer_budget"
                | "oracle_selector"
                | "scripted"
        )
        || method.starts_with("sub_")
}

/// Writes every figure, `summary.csv`, `verdicts.json` and `report.md` into `dir`; returns
/// the report text.
pub fn regenerate(dir: &Path, episodes: &[EpisodeRow], r: &BlendResults) -> Result<String> {
    let fig = dir.join("figures");
    for setting in settings(r) {
        for dist in dists(r, &setting) {
            let sfx = suffix(dist);
            for cond in CONDITIONS {
                let groups: Vec<(String, Vec<f64>)> = methods(r, &setting, dist)
                    .into_iter()
                    .filter(|m| boxed(m))
                    .map(|m| {
                        let v = episodes
                            .iter()
                            .filter(|e| {
                                e.setting == setting
                                    && e.condition == cond.as_str()
                                    && e.method == m
                                    && (e.mixer_train.is_empty() || e.mixer_train == dist.as_str())
                            })
                            .map(|e| e.scratches)
                            .collect();
                        (short(&m), v)
                    })
                    .collect();
                box_plot(
                    &fig.join(format!("scratches_{setting}{sfx}_{}", cond.as_str())),
                    &format!(
                        "Scratches per episode, {} ({setting}, mixers trained on {dist}; all seeds; × mean)",
                        cond.as_str()
                    ),
                    "scratches",
                    &groups,
                )?;
            }
            let c = curves(&r.training, &setting, dist);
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
                &fig.join(format!("sample_efficiency_{setting}{sfx}")),
                &format!("Blending pipeline vs the baselines ({setting}, {dist}; training seed 0)"),
                &[by_steps, scratches, wall],
            )?;
            for kind in mixers(r, &setting, dist) {
                let panels: Vec<Panel> = r
                    .weights
                    .iter()
                    .filter(|w| {
                        w.setting == setting
                            && w.mixer.unwrap_or(MixerKind::Linear) == kind
                            && w.mixer_train.unwrap_or(MixerTrain::General) == dist
                    })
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
                            legend: (i == 0).then_some(SeriesLabelPosition::UpperRight),
                            ..Panel::new(x, "mixer weight w (mean over an episode)", s)
                        }
                    })
                    .collect();
                if !panels.is_empty() {
                    line_panels(
                        &fig.join(format!("mixer_weights_{setting}{sfx}_{kind}")),
                        &format!(
                            "{kind} mixer's weights vs ξ, the other parameters unimpaired ({setting}, {dist}; seed 0)"
                        ),
                        &panels,
                    )?;
                }
            }
            for tr in r
                .weight_traces
                .iter()
                .filter(|t| t.setting == setting && t.mixer_train == dist)
            {
                let w = tr
                    .weights
                    .iter()
                    .map(|(n, ys)| {
                        Series::new(
                            n.clone(),
                            tr.t.iter().copied().zip(ys.iter().copied()).collect(),
                        )
                    })
                    .collect();
                let d = Series::new(
                    "tool–itch distance",
                    tr.t.iter()
                        .copied()
                        .zip(tr.distance.iter().copied())
                        .collect(),
                );
                let weights = Panel {
                    legend: Some(SeriesLabelPosition::UpperRight),
                    ..Panel::new("t, s", "weight w", w)
                };
                let distance = Panel {
                    legend: None,
                    ..Panel::new("t, s", "tool–itch distance, m", vec![d])
                };
                line_panels(
                    &fig.join(format!("mixer_weights_time_{setting}{sfx}_{}", tr.mixer)),
                    &format!(
                        "{} mixer's weights in one general-condition episode ({} scratches; strength {:.2}, limit scale {:.2}, tremor {:.1}° {:.1}° {:.1}°)",
                        tr.mixer,
                        tr.scratches.len(),
                        tr.xi[0],
                        tr.xi[1],
                        tr.xi[2].to_degrees(),
                        tr.xi[3].to_degrees(),
                        tr.xi[4].to_degrees()
                    ),
                    &[weights, distance],
                )?;
            }
        }
    }
    write_summary_csv(dir, r)?;
    write_json(&dir.join("verdicts.json"), &verdicts(r))?;
    let text = report_text(r);
    write_atomic(&dir.join("report.md"), text.as_bytes())?;
    Ok(text)
}

fn write_summary_csv(dir: &Path, r: &BlendResults) -> Result<()> {
    let mut csv = Csv::new(&[
        "setting",
        "mixer_train",
        "condition",
        "method",
        "mixer",
        "seeds",
        "episodes",
        "mean_scratches",
        "ci_low",
        "ci_high",
        "std_scratches",
        "success_rate",
        "mean_return",
        "env_steps",
        "train_seconds",
    ])?;
    for s in &r.summary {
        csv.row([
            s.setting.clone(),
            s.mixer_train.map(|d| d.as_str()).unwrap_or("").into(),
            s.condition.clone(),
            s.method.clone(),
            s.mixer.map(|m| m.as_str()).unwrap_or("").into(),
            s.seeds.to_string(),
            s.episodes.to_string(),
            s.mean_scratches.to_string(),
            s.ci_low.to_string(),
            s.ci_high.to_string(),
            s.std_scratches.to_string(),
            s.success_rate.to_string(),
            s.mean_return.to_string(),
            s.env_steps.to_string(),
            s.train_seconds.to_string(),
        ])?;
    }
    csv.save(&dir.join("summary.csv"))
}

/// One comparison of two methods on one condition.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct VerdictRow {
    pub setting: String,
    /// The block's training distribution.
    pub mixer_train: MixerTrain,
    pub condition: String,
    /// `method` or `method@distribution` where the two sides come from different blocks.
    pub a: String,
    pub b: String,
    /// How A's interval lies against B's.
    pub verdict: Verdict,
    pub a_mean: f64,
    pub b_mean: f64,
}

impl VerdictRow {
    /// The comparison's name, for comparing runs.
    pub fn id(&self) -> String {
        format!(
            "{}/{}/{}: {} vs {}",
            self.setting,
            self.mixer_train.as_str(),
            self.condition,
            self.a,
            self.b
        )
    }
}

/// The pairs a block compares, (A, B, the conditions), A before B.
fn pairs(r: &BlendResults, setting: &str, dist: MixerTrain) -> Vec<(String, String, Vec<String>)> {
    let all: Vec<String> = CONDITIONS.iter().map(|c| c.as_str().to_string()).collect();
    let ms = mixers(r, setting, dist);
    let mut out = Vec::new();
    for m in &ms {
        let b = format!("blend_true_{m}");
        for other in [
            "domain_randomization",
            "xi_conditioned_true",
            "oracle_selector",
        ] {
            out.push((b.clone(), other.to_string(), all.clone()));
        }
        out.push((format!("blend_ukf_{m}"), b.clone(), all.clone()));
    }
    for m in ms.iter().filter(|m| **m != MixerKind::Linear) {
        out.push((
            format!("blend_true_{m}"),
            "blend_true_linear".to_string(),
            all.clone(),
        ));
    }
    out.push((
        "xi_conditioned_true".into(),
        "domain_randomization".into(),
        all.clone(),
    ));
    for imp in SUB_IMPAIRMENTS {
        for other in SUB_IMPAIRMENTS.iter().filter(|o| **o != imp) {
            out.push((
                format!("sub_{}", imp.as_str()),
                format!("sub_{}", other.as_str()),
                vec![imp.as_str().to_string()],
            ));
        }
    }
    out
}

/// Every comparison the report makes, each only where both rows exist.
pub fn verdicts(r: &BlendResults) -> Vec<VerdictRow> {
    let mut out = Vec::new();
    for setting in settings(r) {
        let ds = dists(r, &setting);
        for &dist in &ds {
            for (a, b, conds) in pairs(r, &setting, dist) {
                for c in conds {
                    if let (Some(x), Some(y)) = (
                        row(r, &setting, dist, &c, &a),
                        row(r, &setting, dist, &c, &b),
                    ) {
                        out.push(VerdictRow {
                            setting: setting.clone(),
                            mixer_train: dist,
                            condition: c,
                            a: a.clone(),
                            b: b.clone(),
                            verdict: Verdict::of(interval(x), interval(y)),
                            a_mean: x.mean_scratches,
                            b_mean: y.mean_scratches,
                        });
                    }
                }
            }
        }
        // The mixture-trained mixers against the general-trained ones.
        if ds.len() > 1 {
            for m in mixers(r, &setting, MixerTrain::Mixture) {
                let name = format!("blend_true_{m}");
                for c in CONDITIONS {
                    if let (Some(x), Some(y)) = (
                        row(r, &setting, MixerTrain::Mixture, c.as_str(), &name),
                        row(r, &setting, MixerTrain::General, c.as_str(), &name),
                    ) {
                        out.push(VerdictRow {
                            setting: setting.clone(),
                            mixer_train: MixerTrain::Mixture,
                            condition: c.as_str().into(),
                            a: format!("{name}@mixture"),
                            b: format!("{name}@general"),
                            verdict: Verdict::of(interval(x), interval(y)),
                            a_mean: x.mean_scratches,
                            b_mean: y.mean_scratches,
                        });
                    }
                }
            }
        }
    }
    out
}

fn fmt_ci(s: &SummaryRow) -> String {
    format!(
        "{:.1} [{:.1}, {:.1}]",
        s.mean_scratches, s.ci_low, s.ci_high
    )
}

fn report_text(r: &BlendResults) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Policy blending vs domain randomization (assist env)\n"
    );
    let seeds = r.options.as_ref().map_or(1, |o| o.seeds);
    let _ = writeln!(
        t,
        "Adapter: {}. Whole run {:.0} s of this process (training {:.0} s, evaluation {:.0} s{}); {seeds} training seeds per method. Regenerate with `paramix experiment blend --report-only --out DIR`.\n",
        r.adapter,
        r.wall_seconds,
        r.train_wall_seconds,
        r.eval_wall_seconds,
        r.spm_training_seconds
            .map(|s| format!(", SPM training {s:.0} s"))
            .unwrap_or_default()
    );
    let _ = writeln!(
        t,
        "Each cell: mean scratches per episode over every seed's episodes, with its 95 % bootstrap interval over seeds and episodes in brackets. A comparison is called (A > B or A < B) only where the two intervals separate; otherwise ≈. Env steps and train s are one seed's (sub-policies + mixer for a blend; the seconds are the mean over seeds).\n"
    );
    for setting in settings(r) {
        for dist in dists(r, &setting) {
            let _ = writeln!(t, "## {setting}, mixers and baselines trained on {dist}\n");
            let ms = methods(r, &setting, dist);
            for c in CONDITIONS {
                let cond = c.as_str();
                let episodes = row(r, &setting, dist, cond, &ms[0]).map_or(0, |s| s.episodes);
                let _ = writeln!(
                    t,
                    "### {cond} ({episodes} episodes per seed)\n\n| method | mixer | env steps | train s | seeds | scratches [95 % interval] | per seed | success ≥ 25 |\n|---|---|---|---|---|---|---|---|"
                );
                for m in &ms {
                    if let Some(s) = row(r, &setting, dist, cond, m) {
                        let per: Vec<String> =
                            s.seed_means.iter().map(|x| format!("{x:.1}")).collect();
                        let _ = writeln!(
                            t,
                            "| {m} | {} | {} | {:.0} | {} | {} | {} | {:.0} % |",
                            s.mixer.map(|k| k.as_str()).unwrap_or("–"),
                            s.env_steps,
                            s.train_seconds,
                            s.seeds,
                            fmt_ci(s),
                            per.join(" / "),
                            100.0 * s.success_rate
                        );
                    }
                }
                let _ = writeln!(t);
            }
            let _ = writeln!(
                t,
                "### Comparisons ({setting}, {dist})\n\n| A | B | general | limits | tremor | weakness |\n|---|---|---|---|---|---|"
            );
            let vs: Vec<VerdictRow> = verdicts(r)
                .into_iter()
                .filter(|v| v.setting == setting && v.mixer_train == dist)
                .collect();
            let mut seen: Vec<(String, String)> = Vec::new();
            for v in &vs {
                if seen.contains(&(v.a.clone(), v.b.clone())) {
                    continue;
                }
                seen.push((v.a.clone(), v.b.clone()));
                let _ = write!(t, "| {} | {} |", v.a, v.b);
                for c in CONDITIONS {
                    let cell = vs
                        .iter()
                        .find(|x| x.a == v.a && x.b == v.b && x.condition == c.as_str())
                        .map(|x| {
                            let sym = match x.verdict {
                                Verdict::Above => ">",
                                Verdict::Below => "<",
                                Verdict::Overlap => "≈",
                            };
                            format!(" {sym} ({:.1} vs {:.1}) |", x.a_mean, x.b_mean)
                        })
                        .unwrap_or_else(|| " |".into());
                    t.push_str(&cell);
                }
                let _ = writeln!(t);
            }
            let _ = writeln!(t);
        }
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
    let _ = writeln!(
        t,
        "\n## Training runs\n\n| setting | run | role | trained on | seed | env steps | wall s |\n|---|---|---|---|---|---|---|"
    );
    for tr in &r.training {
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {} | {} | {:.1} |",
            tr.setting,
            tr.name,
            tr.role,
            tr.mixer_train
                .map(|d| d.as_str())
                .unwrap_or("own impairment"),
            tr.seed,
            tr.env_steps,
            tr.wall_seconds
        );
    }
    t
}

/// "holds on …; reversed on …; not separated on …" for A against B over conditions.
fn split(vs: &[&VerdictRow]) -> (Vec<String>, Vec<String>, Vec<String>) {
    let pick = |v: Verdict| -> Vec<String> {
        vs.iter()
            .filter(|x| x.verdict == v)
            .map(|x| format!("{} ({:.1} vs {:.1})", x.condition, x.a_mean, x.b_mean))
            .collect()
    };
    (
        pick(Verdict::Above),
        pick(Verdict::Below),
        pick(Verdict::Overlap),
    )
}

/// A claim "A > B on every condition" stated from its verdicts.
fn claim(text: &str, vs: &[&VerdictRow]) -> Option<String> {
    if vs.is_empty() {
        return None;
    }
    let (above, below, overlap) = split(vs);
    let verdict = if above.len() == vs.len() {
        "holds"
    } else if !below.is_empty() && above.is_empty() {
        "does not hold (reversed where separated)"
    } else if above.is_empty() {
        "not shown (the intervals overlap)"
    } else {
        "holds only in part"
    };
    let mut parts = Vec::new();
    if !above.is_empty() {
        parts.push(format!("A above on {}", above.join(", ")));
    }
    if !below.is_empty() {
        parts.push(format!("A below on {}", below.join(", ")));
    }
    if !overlap.is_empty() {
        parts.push(format!("not separated on {}", overlap.join(", ")));
    }
    Some(format!("{text}: {verdict} — {}.", parts.join("; ")))
}

/// The findings, each stated from the interval comparisons: holding only where the
/// intervals separate.
pub fn findings(r: &BlendResults) -> Vec<String> {
    let all = verdicts(r);
    let mut out = Vec::new();
    for setting in settings(r) {
        for dist in dists(r, &setting) {
            let tag = format!("[{setting}, {dist}]");
            let sel = |a: &str, b: &str| -> Vec<&VerdictRow> {
                all.iter()
                    .filter(|v| {
                        v.setting == setting && v.mixer_train == dist && v.a == a && v.b == b
                    })
                    .collect()
            };
            for m in mixers(r, &setting, dist) {
                let a = format!("blend_true_{m}");
                for (b, what) in [
                    (
                        "domain_randomization",
                        "beats domain randomization at equal budget",
                    ),
                    (
                        "xi_conditioned_true",
                        "beats the ξ̂-conditioned policy at equal budget",
                    ),
                ] {
                    if let Some(l) = claim(
                        &format!("{tag} The {m} blend (true ξ) {what} on every condition"),
                        &sel(&a, b),
                    ) {
                        out.push(l);
                    }
                }
                // Stored as (blend, selector): read the other way round.
                let flipped: Vec<VerdictRow> = sel(&a, "oracle_selector")
                    .iter()
                    .map(|x| VerdictRow {
                        verdict: match x.verdict {
                            Verdict::Above => Verdict::Below,
                            Verdict::Below => Verdict::Above,
                            Verdict::Overlap => Verdict::Overlap,
                        },
                        a_mean: x.b_mean,
                        b_mean: x.a_mean,
                        ..(*x).clone()
                    })
                    .collect();
                if let Some(l) = claim(
                    &format!("{tag} The oracle selector (the ceiling over this bank) lies above the {m} blend (true ξ) on every condition"),
                    &flipped.iter().collect::<Vec<_>>(),
                ) {
                    out.push(l);
                }
                if m != MixerKind::Linear {
                    if let Some(l) = claim(
                        &format!("{tag} The {m} blend beats the linear (study's) blend, true ξ, on every condition"),
                        &sel(&a, "blend_true_linear"),
                    ) {
                        out.push(l);
                    }
                }
                let ukf = sel(&format!("blend_ukf_{m}"), &a);
                if !ukf.is_empty() {
                    let (above, below, _) = split(&ukf);
                    out.push(format!(
                        "{tag} The UKF-fed {m} blend is indistinguishable from the true-ξ one (intervals overlap) on {} of {} conditions{}.",
                        ukf.len() - above.len() - below.len(),
                        ukf.len(),
                        if above.is_empty() && below.is_empty() {
                            String::new()
                        } else {
                            format!(
                                " (separated: {})",
                                above.iter().chain(&below).cloned().collect::<Vec<_>>().join(", ")
                            )
                        }
                    ));
                }
            }
            if let Some(l) = claim(
                &format!(
                    "{tag} The ξ̂-conditioned policy beats domain randomization on every condition"
                ),
                &sel("xi_conditioned_true", "domain_randomization"),
            ) {
                out.push(l);
            }
            if dist == MixerTrain::General || dists(r, &setting).len() == 1 {
                for imp in SUB_IMPAIRMENTS {
                    let own = format!("sub_{}", imp.as_str());
                    let vs: Vec<&VerdictRow> = all
                        .iter()
                        .filter(|v| v.setting == setting && v.mixer_train == dist && v.a == own)
                        .collect();
                    let vs: Vec<VerdictRow> = vs
                        .into_iter()
                        .map(|v| VerdictRow {
                            condition: v.b.clone(),
                            ..v.clone()
                        })
                        .collect();
                    if let Some(l) = claim(
                        &format!(
                            "{tag} sub_{0} beats the other two sub-policies on {0}",
                            imp.as_str()
                        ),
                        &vs.iter().collect::<Vec<_>>(),
                    ) {
                        out.push(l);
                    }
                }
            }
        }
        for m in mixers(r, &setting, MixerTrain::Mixture) {
            let vs: Vec<&VerdictRow> = all
                .iter()
                .filter(|v| v.setting == setting && v.a == format!("blend_true_{m}@mixture"))
                .collect();
            if let Some(l) = claim(
                &format!("[{setting}] The {m} blend trained on the mixture beats the one trained on the general condition on every condition"),
                &vs,
            ) {
                out.push(l);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(method: &str, cond: &str, mean: f64, half: f64) -> SummaryRow {
        SummaryRow {
            setting: "co_optimisation".into(),
            condition: cond.into(),
            method: method.into(),
            mean_scratches: mean,
            std_scratches: 1.0,
            success_rate: 0.0,
            mean_return: 0.0,
            episodes: 10,
            env_steps: 1,
            train_seconds: 1.0,
            mixer: method
                .strip_prefix("blend_true_")
                .and_then(|m| m.parse().ok()),
            mixer_train: (!method.starts_with("sub_") && method != "oracle_selector")
                .then_some(MixerTrain::General),
            seeds: 3,
            ci_low: mean - half,
            ci_high: mean + half,
            seed_means: vec![mean; 3],
        }
    }

    #[test]
    fn a_finding_holds_only_where_the_intervals_separate() {
        let mut r = BlendResults::default();
        for (i, c) in CONDITIONS.iter().enumerate() {
            let c = c.as_str();
            r.summary.push(summary("blend_true_convex", c, 30.0, 2.0));
            // DR far below on general, touching on limits, above elsewhere.
            let dr = [10.0, 27.0, 50.0, 50.0][i];
            r.summary.push(summary("domain_randomization", c, dr, 1.5));
        }
        let v = verdicts(&r);
        let get = |c: &str| {
            v.iter()
                .find(|x| x.condition == c && x.b == "domain_randomization")
                .unwrap()
                .verdict
        };
        assert_eq!(get("general"), Verdict::Above);
        assert_eq!(get("limits"), Verdict::Overlap);
        assert_eq!(get("tremor"), Verdict::Below);
        let f = findings(&r).join("\n");
        assert!(f.contains("holds only in part"), "{f}");
        assert!(
            f.contains("A above on general") && f.contains("not separated on limits"),
            "{f}"
        );
    }
}
