//! How a sweep's points are cut into chunks (one batch each) and shards (a contiguous run of
//! chunks per process or cluster task), and which shard a task is.

use std::ops::Range;
use std::str::FromStr;

use crate::error::{Error, Result};

/// Points, episodes per point and points per chunk: everything the cutting depends on (and
/// none of it on the number of shards).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    pub points: usize,
    pub episodes: usize,
    pub chunk_points: usize,
}

impl Plan {
    pub fn chunks(&self) -> usize {
        self.points.div_ceil(self.chunk_points.max(1))
    }

    /// Points of chunk `c`: c·C .. min((c+1)·C, points).
    pub fn chunk(&self, c: usize) -> Range<usize> {
        let lo = (c * self.chunk_points).min(self.points);
        lo..(lo + self.chunk_points).min(self.points)
    }

    /// Global index of the first env of chunk `c` (point p's episode e is env p·E + e).
    pub fn env_offset(&self, c: usize) -> usize {
        self.chunk(c).start * self.episodes
    }

    /// Chunks of shard k of K: ⌊k·n/K⌋ .. ⌊(k+1)·n/K⌋ of the n chunks.
    pub fn shard_chunks(&self, s: Shard) -> Range<usize> {
        let n = self.chunks();
        (s.index * n / s.count)..((s.index + 1) * n / s.count)
    }

    /// Points of shard `s` (empty when it has no chunk: more shards than chunks).
    pub fn shard_points(&self, s: Shard) -> Range<usize> {
        let c = self.shard_chunks(s);
        if c.is_empty() {
            let at = self.chunk(c.start).start;
            return at..at;
        }
        self.chunk(c.start).start..self.chunk(c.end - 1).end
    }
}

/// Shard `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

/// Environment variables a cluster task's shard index is read from: Slurm job arrays and
/// Kubernetes Indexed Jobs.
pub const INDEX_VARS: [&str; 2] = ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"];

impl Shard {
    /// The whole sweep in one process.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    pub fn new(index: usize, count: usize) -> Result<Self> {
        if count == 0 {
            return Err(Error::config("shard", "K must be ≥ 1 (shard k of K)"));
        }
        if index >= count {
            return Err(Error::config(
                "shard",
                format!("k = {index} is not below K = {count}: shards are numbered 0..K-1"),
            ));
        }
        Ok(Self { index, count })
    }

    /// Shard k of `count` with k read from the first of [`INDEX_VARS`] that `var` finds (a
    /// Slurm array task or a Kubernetes Indexed Job pod).
    pub fn from_task(count: usize, var: impl Fn(&str) -> Option<String>) -> Result<Self> {
        let (name, value) = INDEX_VARS
            .iter()
            .find_map(|n| var(n).map(|v| (*n, v)))
            .ok_or_else(|| {
                Error::config(
                    "shard",
                    format!(
                        "--shards {count} without --shard k/K reads k from {}, and neither is set",
                        INDEX_VARS.join(" or ")
                    ),
                )
            })?;
        let index = value.trim().parse::<usize>().map_err(|_| {
            Error::config("shard", format!("{name} = `{value}` is not a shard index"))
        })?;
        Self::new(index, count)
    }

    /// `shard-k-of-K`, the stem of the shard's files.
    pub fn stem(&self) -> String {
        format!("shard-{}-of-{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = Error;
    /// `k/K`.
    fn from_str(s: &str) -> Result<Self> {
        let bad = || Error::config("shard", format!("`{s}` is not k/K (e.g. 0/4)"));
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let k = k.trim().parse::<usize>().map_err(|_| bad())?;
        let n = n.trim().parse::<usize>().map_err(|_| bad())?;
        Self::new(k, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_every_chunk_once_in_order() {
        let plan = Plan {
            points: 1369,
            episodes: 3,
            chunk_points: 100,
        };
        assert_eq!(plan.chunks(), 14);
        assert_eq!(plan.chunk(13), 1300..1369);
        assert_eq!(plan.env_offset(2), 600);
        for k in [1, 3, 7, 14, 20] {
            let mut next = 0;
            for i in 0..k {
                let p = plan.shard_points(Shard::new(i, k).unwrap());
                assert_eq!(p.start, next, "K = {k}");
                next = p.end;
            }
            assert_eq!(next, 1369, "K = {k}");
        }
        assert_eq!(plan.shard_points(Shard::new(1, 3).unwrap()), 400..900);
    }

    #[test]
    fn shard_indices_are_checked_and_read_from_the_task() {
        assert_eq!(
            "2/5".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 5 }
        );
        let e = "3/3".parse::<Shard>().unwrap_err().to_string();
        assert!(e.contains("shard") && e.contains("k = 3"), "{e}");
        assert!("a/3".parse::<Shard>().is_err() && "1/0".parse::<Shard>().is_err());
        let slurm = |n: &str| (n == "SLURM_ARRAY_TASK_ID").then(|| "2".to_string());
        assert_eq!(Shard::from_task(4, slurm).unwrap().index, 2);
        let k8s = |n: &str| (n == "JOB_COMPLETION_INDEX").then(|| "3".to_string());
        assert_eq!(Shard::from_task(4, k8s).unwrap().index, 3);
        let e = Shard::from_task(4, |_| None).unwrap_err().to_string();
        assert!(e.contains("SLURM_ARRAY_TASK_ID"), "{e}");
        assert!(Shard::from_task(2, k8s).is_err());
    }
}
