//! What a sweep keeps of each point: statistics over the point's episodes.

use serde::{Deserialize, Serialize};

use crate::app::fly_assist::SUCCESS_SCRATCHES;
use crate::engine::spec::EpisodeEnd;
use crate::envs::EnvName;
use crate::error::{Error, Result};

/// A per-point statistic over the point's episodes (see the module docs of [`crate::sweep`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    Return,
    ReturnStd,
    TrackingError,
    TrackingErrorStd,
    SettlingTime,
    SettledFraction,
    TerminatedFraction,
    Scratches,
    SuccessFraction,
    MetricSum,
    MetricMean,
    Aux,
    Length,
}

impl Metric {
    /// Every metric.
    pub const ALL: [Metric; 13] = [
        Metric::Return,
        Metric::ReturnStd,
        Metric::TrackingError,
        Metric::TrackingErrorStd,
        Metric::SettlingTime,
        Metric::SettledFraction,
        Metric::TerminatedFraction,
        Metric::Scratches,
        Metric::SuccessFraction,
        Metric::MetricSum,
        Metric::MetricMean,
        Metric::Aux,
        Metric::Length,
    ];

    /// The column name (as written in the sweep file).
    pub fn name(self) -> &'static str {
        match self {
            Metric::Return => "return",
            Metric::ReturnStd => "return_std",
            Metric::TrackingError => "tracking_error",
            Metric::TrackingErrorStd => "tracking_error_std",
            Metric::SettlingTime => "settling_time",
            Metric::SettledFraction => "settled_fraction",
            Metric::TerminatedFraction => "terminated_fraction",
            Metric::Scratches => "scratches",
            Metric::SuccessFraction => "success_fraction",
            Metric::MetricSum => "metric_sum",
            Metric::MetricMean => "metric_mean",
            Metric::Aux => "aux",
            Metric::Length => "length",
        }
    }

    /// What a figure's axis or colour bar says.
    pub fn label(name: &str) -> String {
        match name {
            "return" => "mean return".into(),
            "return_std" => "std of the return".into(),
            "tracking_error" => "mean tracking error (m)".into(),
            "tracking_error_std" => "std of the tracking error (m)".into(),
            "settling_time" => "mean x settling time (s)".into(),
            "settled_fraction" => "fraction of episodes settled".into(),
            "terminated_fraction" => "fraction of episodes terminated".into(),
            "scratches" => "scratches per episode".into(),
            "success_fraction" => "fraction of episodes with ≥ 25 scratches".into(),
            "length" => "episode length (inner steps)".into(),
            other => other.replace('_', " "),
        }
    }

    /// The metric named `name` (a column name, as [`Metric::name`] gives).
    pub fn from_name(name: &str) -> Option<Metric> {
        Metric::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The metrics kept when the sweep file names none: the env's
    /// ([`crate::envs::Env::SWEEP_METRICS`]).
    pub fn defaults(env: EnvName) -> Vec<Metric> {
        env.sweep_metrics()
            .iter()
            .map(|n| {
                Metric::from_name(n).unwrap_or_else(|| panic!("{}: no metric `{n}`", env.as_str()))
            })
            .collect()
    }

    /// Refuses a metric that the env does not have: one that another env declares its own
    /// ([`crate::envs::Env::OWN_METRICS`]).
    pub fn check(self, env: EnvName) -> Result<()> {
        let owner = EnvName::ALL
            .iter()
            .copied()
            .find(|e| e.own_metrics().contains(&self.name()));
        match owner {
            Some(e) if e != env => Err(Error::config(
                "metrics",
                format!(
                    "`{}` is a metric of the {} env; this sweep's env is {} (use `metric_mean`, \
                     `metric_sum` or `aux` for its own)",
                    self.name(),
                    e.as_str(),
                    env.as_str()
                ),
            )),
            _ => Ok(()),
        }
    }

    /// The statistic over `eps` (None where it has no value: no episode settled).
    pub fn of(self, eps: &[EpisodeEnd]) -> Option<f64> {
        use Metric::*;
        let per_step = |e: &EpisodeEnd| e.metric_sum as f64 / e.inner_steps.max(1) as f64;
        let frac = |f: &dyn Fn(&EpisodeEnd) -> bool| {
            eps.iter().filter(|e| f(e)).count() as f64 / eps.len().max(1) as f64
        };
        let value = match self {
            Return => mean(eps.iter().map(|e| e.episode_return as f64)),
            ReturnStd => std(eps.iter().map(|e| e.episode_return as f64)),
            TrackingError | MetricMean => mean(eps.iter().map(per_step)),
            TrackingErrorStd => std(eps.iter().map(per_step)),
            SettlingTime => {
                let settled: Vec<f64> = eps
                    .iter()
                    .filter(|e| e.aux >= 0.0)
                    .map(|e| e.aux as f64)
                    .collect();
                if settled.is_empty() {
                    return None;
                }
                mean(settled.into_iter())
            }
            SettledFraction => frac(&|e| e.aux >= 0.0),
            TerminatedFraction => frac(&|e| e.terminated),
            Scratches | MetricSum => mean(eps.iter().map(|e| e.metric_sum as f64)),
            SuccessFraction => frac(&|e| e.metric_sum >= SUCCESS_SCRATCHES),
            Aux => mean(eps.iter().map(|e| e.aux as f64)),
            Length => mean(eps.iter().map(|e| e.inner_steps as f64)),
        };
        value.is_finite().then_some(value)
    }
}

/// Mean in the order given (so that it is the same number however the points were batched).
fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (n, s) = v.fold((0usize, 0.0), |(n, s), x| (n + 1, s + x));
    s / n.max(1) as f64
}

/// Sample standard deviation (0 for one episode).
fn std(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = mean(v.clone());
    let (n, ss) = v.fold((0usize, 0.0), |(n, s), x| (n + 1, s + (x - m) * (x - m)));
    (ss / (n.max(2) - 1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(ret: f32, metric: f32, steps: u32, aux: f32, terminated: bool) -> EpisodeEnd {
        EpisodeEnd {
            env: 0,
            episode_return: ret,
            length: 1,
            inner_steps: steps,
            metric_sum: metric,
            aux,
            terminated,
        }
    }

    #[test]
    fn statistics_over_episodes() {
        let eps = [
            ep(10.0, 20.0, 10, 1.5, false),
            ep(20.0, 40.0, 20, -1.0, true),
        ];
        assert_eq!(Metric::Return.of(&eps), Some(15.0));
        assert_eq!(Metric::ReturnStd.of(&eps), Some(50f64.sqrt()));
        assert_eq!(Metric::TrackingError.of(&eps), Some(2.0));
        assert_eq!(Metric::SettlingTime.of(&eps), Some(1.5));
        assert_eq!(Metric::SettledFraction.of(&eps), Some(0.5));
        assert_eq!(Metric::TerminatedFraction.of(&eps), Some(0.5));
        assert_eq!(Metric::SuccessFraction.of(&eps), Some(0.5));
        assert_eq!(Metric::Length.of(&eps), Some(15.0));
        assert_eq!(Metric::SettlingTime.of(&eps[1..]), None);
        assert_eq!(Metric::ReturnStd.of(&eps[..1]), Some(0.0));
        assert!(Metric::Scratches.check(EnvName::Octorotor).is_err());
        assert!(Metric::Return.check(EnvName::Pendulum).is_ok());
    }

    /// Every env's declared metrics exist, and the defaults are what each env keeps.
    #[test]
    fn the_envs_declare_metrics_that_exist() {
        use Metric::*;
        for e in EnvName::ALL {
            assert!(!Metric::defaults(*e).is_empty());
            for n in e.own_metrics() {
                let m = Metric::from_name(n).unwrap();
                assert!(m.check(*e).is_ok(), "{n}");
            }
        }
        for m in Metric::ALL {
            assert_eq!(Metric::from_name(m.name()), Some(m));
        }
        assert_eq!(
            Metric::defaults(EnvName::Octorotor),
            [
                TrackingError,
                TrackingErrorStd,
                Return,
                SettlingTime,
                SettledFraction,
                TerminatedFraction
            ]
        );
        assert_eq!(
            Metric::defaults(EnvName::Assist),
            [Scratches, SuccessFraction, Return, ReturnStd]
        );
        for e in [EnvName::Pendulum, EnvName::Dummy] {
            assert_eq!(
                Metric::defaults(e),
                [Return, ReturnStd, MetricMean, TerminatedFraction]
            );
        }
        assert!(Metric::TrackingError.check(EnvName::Assist).is_err());
        assert!(Metric::SettledFraction.check(EnvName::Dummy).is_err());
        assert!(Metric::SuccessFraction.check(EnvName::Assist).is_ok());
    }
}
