//! Intervals for a study's means: a percentile bootstrap over training seeds and evaluation
//! episodes (hierarchical: resample the seeds with replacement, then each drawn seed's
//! episodes with replacement, and take the mean of everything drawn), and the verdict of
//! comparing two intervals — a difference is called only where they separate.

use serde::{Deserialize, Serialize};

/// Resamples per interval (the report's default).
pub const RESAMPLES: usize = 2000;

/// A two-sided interval of a mean.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    pub low: f64,
    pub high: f64,
}

/// SplitMix64: a small, fixed generator, so that an interval is a function of its data and
/// seed alone.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in 0..n (n ≥ 1), by the multiply-shift map (bias < n/2⁶⁴).
    fn below(&mut self, n: usize) -> usize {
        ((self.next() as u128 * n as u128) >> 64) as usize
    }
}

/// The `q`-quantile (0 ≤ q ≤ 1) of sorted values, linearly interpolated.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos - pos.floor());
    if i + 1 < sorted.len() {
        sorted[i] * (1.0 - f) + sorted[i + 1] * f
    } else {
        sorted[i]
    }
}

/// The `level` (e.g. 0.95) percentile-bootstrap interval of the mean over every value of
/// `groups` (one group per training seed, its evaluation episodes), `resamples` resamples,
/// drawn from `seed`. With one group it is the plain bootstrap over its values. Empty
/// groups are ignored; with no values at all the interval is NaN.
pub fn hierarchical(groups: &[Vec<f64>], resamples: usize, level: f64, seed: u64) -> Interval {
    let groups: Vec<&Vec<f64>> = groups.iter().filter(|g| !g.is_empty()).collect();
    if groups.is_empty() || resamples == 0 {
        return Interval {
            low: f64::NAN,
            high: f64::NAN,
        };
    }
    let mut rng = SplitMix(seed ^ 0xb007_57a9_0000_0001);
    let k = groups.len();
    let mut means = Vec::with_capacity(resamples);
    for _ in 0..resamples {
        let (mut sum, mut count) = (0.0, 0usize);
        for _ in 0..k {
            let g = groups[rng.below(k)];
            for _ in 0..g.len() {
                sum += g[rng.below(g.len())];
            }
            count += g.len();
        }
        means.push(sum / count as f64);
    }
    means.sort_by(f64::total_cmp);
    let a = (1.0 - level) / 2.0;
    Interval {
        low: quantile(&means, a),
        high: quantile(&means, 1.0 - a),
    }
}

/// How two intervals compare.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// A's interval lies wholly above B's.
    Above,
    /// A's interval lies wholly below B's.
    Below,
    /// They overlap: no difference is called.
    Overlap,
}

impl Verdict {
    pub fn of(a: Interval, b: Interval) -> Self {
        if a.low > b.high {
            Verdict::Above
        } else if a.high < b.low {
            Verdict::Below
        } else {
            Verdict::Overlap
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Above => "above",
            Verdict::Below => "below",
            Verdict::Overlap => "overlap",
        }
    }
}

/// A seed for a cell's interval from its name (FNV-1a), so that every cell draws its own
/// resamples and a report regenerates the same intervals.
pub fn seed_of(name: &str) -> u64 {
    crate::hash::fnv1a(&[name.as_bytes()])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Normal(μ, σ) draws from a fixed generator (Box–Muller).
    fn normals(rng: &mut SplitMix, n: usize, mu: f64, sd: f64) -> Vec<f64> {
        (0..n)
            .map(|_| {
                let u1 = ((rng.next() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
                let u2 = (rng.next() >> 11) as f64 / (1u64 << 53) as f64;
                mu + sd * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
            })
            .collect()
    }

    #[test]
    fn the_interval_is_ordered_and_shrinks_with_more_data() {
        let mut rng = SplitMix(5);
        let small = vec![normals(&mut rng, 20, 10.0, 3.0)];
        let big = vec![normals(&mut rng, 2000, 10.0, 3.0)];
        let mean = |g: &[Vec<f64>]| g[0].iter().sum::<f64>() / g[0].len() as f64;
        for g in [&small, &big] {
            let i = hierarchical(g, 1000, 0.95, 1);
            assert!(i.low < mean(g) && mean(g) < i.high, "{i:?}");
        }
        let (a, b) = (
            hierarchical(&small, 1000, 0.95, 1),
            hierarchical(&big, 1000, 0.95, 1),
        );
        assert!(b.high - b.low < 0.5 * (a.high - a.low), "{a:?} {b:?}");
        // A narrower level gives a narrower interval inside the wider one.
        let c = hierarchical(&small, 1000, 0.5, 1);
        assert!(c.low > a.low && c.high < a.high);
        // Constant data: a point.
        let k = hierarchical(&[vec![3.0; 10], vec![3.0; 10]], 200, 0.95, 2);
        assert_eq!((k.low, k.high), (3.0, 3.0));
        // Same seed, same interval; no data, NaN.
        assert_eq!(a, hierarchical(&small, 1000, 0.95, 1));
        assert!(hierarchical(&[vec![]], 100, 0.95, 1).low.is_nan());
    }

    #[test]
    fn the_plain_bootstrap_covers_the_mean_about_95_percent() {
        let mut rng = SplitMix(11);
        let reps = 400;
        let covered = (0..reps)
            .filter(|&r| {
                let g = vec![normals(&mut rng, 60, 5.0, 2.0)];
                let i = hierarchical(&g, 500, 0.95, r as u64);
                i.low <= 5.0 && 5.0 <= i.high
            })
            .count() as f64
            / reps as f64;
        // The percentile bootstrap of a mean of 60 normals covers ≈ 0.94; 400 repetitions
        // have a standard error of ≈ 0.012.
        assert!((0.89..=0.985).contains(&covered), "coverage {covered}");
    }

    #[test]
    fn seed_to_seed_variation_widens_the_interval() {
        // Five seeds whose means differ by ±2 (a seed effect), 100 episodes each of sd 1:
        // the episodes alone would give an interval of ≈ ±0.09.
        let mut rng = SplitMix(3);
        let groups: Vec<Vec<f64>> = [-2.0, -1.0, 0.0, 1.0, 2.0]
            .iter()
            .map(|&m| normals(&mut rng, 100, 10.0 + m, 1.0))
            .collect();
        let i = hierarchical(&groups, 2000, 0.95, 9);
        assert!(i.high - i.low > 1.5, "{i:?}");
        let pooled = vec![groups.concat()];
        let p = hierarchical(&pooled, 2000, 0.95, 9);
        assert!(p.high - p.low < 0.5, "{p:?}");
        // Coverage over repeated studies of 5 seeds with a seed effect of sd 1.
        let reps = 300;
        let covered = (0..reps)
            .filter(|&r| {
                let effects = normals(&mut rng, 5, 0.0, 1.0);
                let g: Vec<Vec<f64>> = effects
                    .iter()
                    .map(|&m| normals(&mut rng, 50, 10.0 + m, 1.0))
                    .collect();
                let i = hierarchical(&g, 400, 0.95, r as u64);
                i.low <= 10.0 && 10.0 <= i.high
            })
            .count() as f64
            / reps as f64;
        // With 5 seeds the percentile bootstrap under-covers (≈ 0.85): it is the honest
        // interval of what 5 seeds tell, not a 95 % guarantee.
        assert!((0.7..=0.99).contains(&covered), "coverage {covered}");
    }

    #[test]
    fn verdicts_call_a_difference_only_where_intervals_separate() {
        let i = |low, high| Interval { low, high };
        assert_eq!(Verdict::of(i(5.0, 6.0), i(1.0, 4.9)), Verdict::Above);
        assert_eq!(Verdict::of(i(1.0, 4.9), i(5.0, 6.0)), Verdict::Below);
        assert_eq!(Verdict::of(i(1.0, 5.0), i(5.0, 6.0)), Verdict::Overlap);
        assert_eq!(Verdict::of(i(1.0, 9.0), i(5.0, 6.0)), Verdict::Overlap);
        assert_ne!(seed_of("a"), seed_of("b"));
    }
}
