//! Running every env of a batch to the end of its first episode: the evaluation protocol of
//! `paramix eval` and of sweeps (one episode per env from `reset(seed)`, plain starts).

use crate::engine::spec::{EpisodeEnd, VecEnv};
use crate::error::{Error, Result};

/// Most agent steps [`first_episodes`] runs before giving up on episodes that never end.
pub const MAX_EPISODE_STEPS: u64 = 1_000_000;

/// How the envs are acted on.
pub enum Acting<'a> {
    /// The same actions `[N, action_dim]` at every step, `k` agent steps per dispatch
    /// (`rollout`; no host round trip per step). `k` must not exceed the shortest episode
    /// that can follow a first one in the same dispatch, or that first episode is lost (an
    /// error says so); an episode's own length is always safe.
    Held { actions: &'a [f32], k: u32 },
    /// Actions computed from each step's observations `[N, obs_dim]`, one `step` at a time.
    Observing(&'a dyn Fn(&[f32]) -> Result<Vec<f32>>),
}

/// Resets `env` with `seed` and runs it until every env has ended its first episode;
/// returns those episodes in env order. `what` names the run in errors.
pub fn first_episodes(
    env: &mut dyn VecEnv,
    seed: u64,
    acting: Acting,
    what: &str,
) -> Result<Vec<EpisodeEnd>> {
    let n = env.num_envs();
    let mut obs = env.reset(seed)?;
    let mut first: Vec<Option<EpisodeEnd>> = vec![None; n];
    let mut left = n;
    let mut steps = 0u64;
    while left > 0 && steps < MAX_EPISODE_STEPS {
        match &acting {
            Acting::Held { actions, k } => {
                let k = (*k).max(1);
                let stats = env.rollout(actions, k)?;
                steps += k as u64;
                for (i, (done, end)) in stats
                    .episodes_done
                    .iter()
                    .zip(stats.last_episode)
                    .enumerate()
                {
                    if first[i].is_some() || *done == 0 {
                        continue;
                    }
                    if *done > 1 {
                        return Err(Error::config(
                            "steps per dispatch",
                            format!(
                                "{what}: env {i} ended {done} episodes in one dispatch of {k} \
                                 agent steps, so its first episode is not known"
                            ),
                        ));
                    }
                    first[i] = end;
                    left -= 1;
                }
            }
            Acting::Observing(act) => {
                let batch = env.step(&act(&obs)?)?;
                steps += 1;
                for e in &batch.ended {
                    if first[e.env].is_none() {
                        first[e.env] = Some(*e);
                        left -= 1;
                    }
                }
                obs = batch.obs;
            }
        }
    }
    first
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| Error::EpisodeDidNotEnd {
            what: what.to_string(),
            steps,
        })
}
