//! The assist env end to end: GPU (software adapter) against the CPU twin over hundreds of
//! steps with autoresets, determinism, the impairments' effects measured on the scripted
//! controller over 1000 envs, and the `fly` CLI.

use paramix::app::fly_assist::{self, ScratchSpec};
use paramix::engine::rng::RngKey;
use paramix::engine::{Backend, CpuRunner, GpuRunner, RunnerOptions, VecEnv};
use paramix::envs::assist::{Assist, AssistConfig, Impairment, Mode, Scripted, State};
use paramix::Dist;

fn general_coop() -> AssistConfig {
    AssistConfig {
        mode: Mode::CoOptimisation,
        scripted: Some(Scripted::default()),
        action_noise_std: 0.2,
        ..AssistConfig::default().with_impairment(Impairment::General)
    }
}

/// Deterministic pseudo-random actions in [−1.2, 1.2] (slightly outside the box, so the
/// clipping path runs) for step `t`.
fn actions(n: usize, dim: usize, t: u32) -> Vec<f32> {
    (0..n * dim)
        .map(|i| 2.4 * RngKey::new(77, i as u32, t).uniform(0) - 1.2)
        .collect()
}

/// Largest absolute difference between two states' float fields (forces in N divided by
/// the 1000 N/m contact stiffness, i.e. as depths), with equal step counters.
fn state_diff(a: &State, b: &State) -> f32 {
    assert_eq!(a.step, b.step, "step counters differ");
    let kin = |s: &State| {
        let mut v: Vec<f32> = [
            s.rq.as_slice(),
            &s.rt,
            &s.hq,
            &s.ht,
            &s.tool,
            &s.itch,
            &s.last,
        ]
        .concat();
        v.extend([
            s.itch_limb,
            s.itch_along,
            s.itch_lat,
            s.itch_perp,
            s.f_target / 1000.0,
            s.f_total / 1000.0,
            s.first_scratch,
        ]);
        v
    };
    max_diff(&kin(a), &kin(b))
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Largest difference of the observations' kinematic entries (m, rad) and of their two
/// contact forces (N = 1000 N/m × depth, so a thousand times the positions' scale).
///
/// Tolerances: 1e-3 m or rad, 0.25 N. The two backends agree to ~1e-6 until a contact's
/// on/off state differs by rounding in one sub-step (a tool within ~1e-7 m of the skin):
/// the implicit contact stiffness then acts in one and not the other, a transient of up to
/// ~3e-4 rad (0.1 N) that decays within a few steps.
const KIN_TOL: f32 = 1e-3;
const FORCE_TOL: f32 = 0.25;
fn obs_diff(a: &[f32], b: &[f32]) -> (f32, f32) {
    let d = paramix::envs::assist::OBS_DIM;
    let (mut kin, mut force) = (0.0f32, 0.0f32);
    for (ra, rb) in a.chunks(d).zip(b.chunks(d)) {
        kin = kin.max(max_diff(&ra[..16], &rb[..16]));
        force = force.max(max_diff(&ra[16..], &rb[16..]));
    }
    (kin, force)
}

/// Steps the GPU batch and the CPU twin side by side for `steps` agent steps and checks
/// every observation, reward, flag and ended episode, then the full states.
fn parity(config: AssistConfig, n: usize, steps: u32, desync: bool) {
    let ctx = crate::gpu_or_skip!();
    let model = Assist::new(config).unwrap();
    let dim = model.config.action_dim();
    let opts = RunnerOptions {
        desync,
        ..RunnerOptions::default()
    };
    let mut g = GpuRunner::new(ctx, model.clone(), n, opts.clone()).unwrap();
    let mut c = CpuRunner::new(model, n, opts).unwrap();
    let (og, oc) = (g.reset(11).unwrap(), c.reset(11).unwrap());
    assert!(
        max_diff(&og, &oc) < 1e-5,
        "reset obs differ by {}",
        max_diff(&og, &oc)
    );
    let (mut worst_obs, mut worst_force, mut worst_reward, mut resets, mut scratches) =
        (0.0f32, 0.0f32, 0.0f32, 0, 0.0);
    for t in 0..steps {
        let a = actions(n, dim, t);
        let (bg, bc) = (g.step(&a).unwrap(), c.step(&a).unwrap());
        assert_eq!(
            bg.truncated, bc.truncated,
            "step {t}: truncation flags differ"
        );
        assert_eq!(bg.terminated, bc.terminated);
        assert_eq!(
            bg.ended.len(),
            bc.ended.len(),
            "step {t}: ended episodes differ"
        );
        for (eg, ec) in bg.ended.iter().zip(&bc.ended) {
            assert_eq!(
                (eg.env, eg.length, eg.metric_sum),
                (ec.env, ec.length, ec.metric_sum),
                "step {t}: episode ends differ"
            );
            assert!(
                (eg.aux - ec.aux).abs() < 1e-5,
                "step {t}: first scratch at {} vs {} s",
                eg.aux,
                ec.aux
            );
            assert!(
                (eg.episode_return - ec.episode_return).abs() < 1e-2,
                "step {t}: returns {} vs {}",
                eg.episode_return,
                ec.episode_return
            );
            scratches += eg.metric_sum;
        }
        resets += bg.ended.len();
        let (kin, force) = obs_diff(&bg.obs, &bc.obs);
        worst_obs = worst_obs.max(kin);
        worst_force = worst_force.max(force);
        worst_reward = worst_reward.max(max_diff(&bg.reward, &bc.reward));
        for e in &bg.ended {
            let d = g.spec().obs_dim();
            let row = e.env * d..(e.env + 1) * d;
            let (kin, force) = obs_diff(&bg.final_obs[row.clone()], &bc.final_obs[row]);
            assert!(
                kin < KIN_TOL && force < FORCE_TOL,
                "step {t}: final obs of env {}",
                e.env
            );
        }
    }
    let (sg, sc) = (g.states().unwrap(), c.states());
    let worst_state = sg
        .iter()
        .zip(&sc)
        .map(|(a, b)| state_diff(a, b))
        .fold(0.0, f32::max);
    eprintln!("parity over {steps} steps × {n} envs: {resets} autoresets, {scratches} scratches; max |Δ| obs {worst_obs:e} (m, rad), forces {worst_force:e} N, reward {worst_reward:e}, state {worst_state:e}");
    assert!(resets >= n, "only {resets} autoresets in {steps} steps");
    assert!(
        worst_obs < KIN_TOL && worst_force < FORCE_TOL && worst_reward < 1e-3 && worst_state < 1e-3,
        "GPU and CPU drift apart"
    );
}

#[test]
fn assist_gpu_matches_cpu_in_co_optimisation_with_every_impairment() {
    // Scripted robot, random human actions, all three impairments, involuntary-motion
    // noise, desynchronised starts: 300 steps, so every env resets at least once.
    parity(general_coop(), 256, 300, true);
}

#[test]
fn assist_gpu_matches_cpu_with_random_robot_actions() {
    let config = AssistConfig::default().with_impairment(Impairment::Tremor);
    parity(config, 256, 250, false);
}

#[test]
fn assist_gpu_matches_cpu_at_other_sub_step_counts() {
    // The shader unrolls its sub-steps (blocks of 8 in a loop, then 4, 2 and 1 as the count's
    // binary digits ask): 13 = 8 + 4 + 1 runs the loop, 2 and 3 the short paths alone.
    for substeps in [13, 2, 3] {
        let config = AssistConfig {
            substeps,
            ..general_coop()
        };
        parity(config, 64, 210, true);
    }
}

#[test]
fn assist_rollouts_match_between_gpu_and_cpu() {
    let ctx = crate::gpu_or_skip!();
    let model = Assist::new(general_coop()).unwrap();
    let n = 200;
    let mut g = GpuRunner::new(ctx, model.clone(), n, RunnerOptions::default()).unwrap();
    let mut c = CpuRunner::new(model, n, RunnerOptions::default()).unwrap();
    g.reset(5).unwrap();
    c.reset(5).unwrap();
    let a = actions(n, 7, 0);
    for _ in 0..3 {
        let (rg, rc) = (g.rollout(&a, 100).unwrap(), c.rollout(&a, 100).unwrap());
        assert_eq!(rg.episodes_done, rc.episodes_done);
        assert!(max_diff(&rg.reward_sum, &rc.reward_sum) < 1e-2);
        for (eg, ec) in rg.last_episode.iter().zip(&rc.last_episode) {
            assert_eq!(eg.map(|e| e.metric_sum), ec.map(|e| e.metric_sum));
        }
    }
    let worst = g
        .states()
        .unwrap()
        .iter()
        .zip(c.states().iter())
        .map(|(a, b)| state_diff(a, b))
        .fold(0.0, f32::max);
    assert!(worst < 1e-3, "{worst}");
}

#[test]
fn assist_traces_match_between_gpu_and_cpu() {
    // Trace rows (one per agent step) of 8 traced envs over a 60-step rollout.
    let ctx = crate::gpu_or_skip!();
    let model = Assist::new(general_coop()).unwrap();
    let (n, k) = (64, 60);
    let opts = RunnerOptions {
        trace_envs: 8,
        trace_steps: k as usize,
        ..RunnerOptions::default()
    };
    let mut g = GpuRunner::new(ctx, model.clone(), n, opts.clone()).unwrap();
    let mut c = CpuRunner::new(model, n, opts).unwrap();
    g.reset(9).unwrap();
    c.reset(9).unwrap();
    let a = actions(n, 7, 1);
    g.rollout(&a, k).unwrap();
    c.rollout(&a, k).unwrap();
    let (tg, tc) = (g.trace().unwrap(), c.trace().unwrap());
    let dim = paramix::envs::assist::TRACE_DIM;
    assert_eq!(tg.len(), 8 * k as usize * dim);
    for (rg, rc) in tg.chunks(dim).zip(tc.chunks(dim)) {
        // Forces (columns 12, 13) in N; everything else in m, rad, s or reward units.
        for j in 0..dim {
            let tol = if j == 12 || j == 13 {
                FORCE_TOL
            } else {
                KIN_TOL
            };
            assert!(
                (rg[j] - rc[j]).abs() < tol,
                "trace column {j}: {} vs {}",
                rg[j],
                rc[j]
            );
        }
    }
    // Rows are [step][env]: env 0's clock advances by 0.1 s per row, and the scripted tool
    // scratches in some traced env.
    assert!(
        (tg[8 * dim] - tg[0] - 0.1).abs() < 1e-5,
        "t {} then {}",
        tg[0],
        tg[8 * dim]
    );
    assert!(
        tc.chunks(dim).any(|r| r[14] == 1.0),
        "no scratch in the traced envs"
    );
}

/// Final states after `steps` scripted steps of `n` envs with `seed`.
fn run_states(backend: &Backend, n: usize, seed: u64, steps: u32) -> Vec<State> {
    let model = Assist::new(general_coop()).unwrap();
    let a = actions(n, 7, 3);
    match backend {
        Backend::Wgpu(ctx) => {
            let mut g = GpuRunner::new(ctx.clone(), model, n, RunnerOptions::default()).unwrap();
            g.reset(seed).unwrap();
            g.rollout(&a, steps).unwrap();
            g.states().unwrap()
        }
        _ => {
            let mut c = CpuRunner::new(model, n, RunnerOptions::default()).unwrap();
            c.reset(seed).unwrap();
            c.rollout(&a, steps).unwrap();
            c.states()
        }
    }
}

fn bits(s: &[State]) -> Vec<u32> {
    bytemuck::cast_slice(s).to_vec()
}

#[test]
fn assist_is_deterministic_and_independent_of_the_batch_size() {
    let mut backends = vec![Backend::Cpu];
    if let Some(ctx) = crate::gpu_part!() {
        backends.push(Backend::Wgpu(ctx));
    }
    for b in &backends {
        let a = run_states(b, 300, 42, 120);
        assert_eq!(
            bits(&a),
            bits(&run_states(b, 300, 42, 120)),
            "{}: same seed, different result",
            b.name()
        );
        let other = run_states(b, 300, 43, 120);
        let differ = a.iter().zip(&other).filter(|(x, y)| x != y).count();
        assert!(
            differ >= 295,
            "{}: seed 43 changed only {differ} of 300 envs",
            b.name()
        );
        // `actions` lays actions out by flat index, so the first 77 envs of both batches
        // get the same ones: their results must not depend on N.
        let small = run_states(b, 77, 42, 120);
        assert_eq!(
            bits(&small),
            bits(&a[..77]),
            "{}: N = 77 and N = 300 disagree",
            b.name()
        );
    }
}

// ---------------------------------------------------------------------------------------
// Impairment effects, measured on the scripted controller over 1000 envs (CPU twin; the
// parity tests above tie it to the shader).

const N: usize = 1000;
const SHOULDER: usize = 13;

/// Observations after every step of one episode, `[step][env · OBS_DIM + j]`, and the
/// envs' parameters.
fn episode(
    config: AssistConfig,
    human: impl Fn(u32) -> [f32; 3],
) -> (Vec<Vec<f32>>, Vec<paramix::envs::assist::Params>) {
    episode_with(
        AssistConfig {
            scripted: Some(Scripted::default()),
            ..config
        },
        human,
    )
}

/// As [`episode`], with the robot as `config` says (scripted, or holding still).
fn episode_with(
    config: AssistConfig,
    human: impl Fn(u32) -> [f32; 3],
) -> (Vec<Vec<f32>>, Vec<paramix::envs::assist::Params>) {
    let model = Assist::new(config).unwrap();
    let dim = model.config.action_dim();
    let mut env = CpuRunner::new(model, N, RunnerOptions::default()).unwrap();
    env.reset(2024).unwrap();
    let params = env.params();
    let obs = (0..200)
        .map(|t| {
            let h = human(t);
            let a: Vec<f32> = (0..N)
                .flat_map(|_| [0.0, 0.0, 0.0, 0.0, h[0], h[1], h[2]].into_iter().take(dim))
                .collect();
            env.step(&a).unwrap().obs
        })
        .collect();
    (obs, params)
}

fn with_param(config: AssistConfig, name: &str, d: Dist) -> AssistConfig {
    let params = config.params.clone().with(name, d).unwrap();
    AssistConfig { params, ..config }
}

fn at(obs: &[Vec<f32>], t: usize, env: usize, j: usize) -> f32 {
    obs[t][env * paramix::envs::assist::OBS_DIM + j]
}

#[test]
fn weakness_makes_the_arm_sag_further_than_full_strength() {
    let rest = 30f32.to_radians();
    // Mean sag of the shoulder below its resting angle, degrees, over the whole episode
    // (reach, contact and rubbing included) and over all envs.
    let sag = |s: f32| {
        let (obs, _) = episode(
            with_param(
                AssistConfig::default(),
                "strength",
                Dist::Fixed { value: s },
            ),
            |_| [0.0; 3],
        );
        let sum: f32 = (0..200)
            .flat_map(|t| (0..N).map(move |e| (t, e)))
            .map(|(t, e)| rest - at(&obs, t, e, SHOULDER))
            .sum();
        (sum / (200 * N) as f32).to_degrees()
    };
    let (full, weak) = (sag(1.0), sag(0.25));
    eprintln!("shoulder sag over an episode: strength 1 → {full:.2}°, strength 0.25 → {weak:.2}°");
    assert!(full.abs() < 2.0, "strength 1 sags {full}°");
    assert!(
        weak > full + 8.0,
        "strength 0.25 sags {weak}° vs {full}° at strength 1"
    );

    // Under the study's weakness distribution, the weaker the arm, the further it sags.
    let (obs, params) = episode(
        AssistConfig::default().with_impairment(Impairment::Weakness),
        |_| [0.0; 3],
    );
    let xs: Vec<f64> = params.iter().map(|p| p.strength as f64).collect();
    let ys: Vec<f64> = (0..N)
        .map(|e| (rest - at(&obs, 10, e, SHOULDER)) as f64)
        .collect();
    let r = correlation(&xs, &ys);
    eprintln!("weakness preset: correlation of strength and sag {r:.3}");
    assert!(r < -0.8, "correlation {r}");
}

fn correlation(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let cov: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
    cov / (vx * vy).sqrt()
}

/// Per env and joint, max − min of the human joint angle over the episode while the human
/// actions sweep +1 for 100 steps, then −1 (co-optimisation, scripted robot).
fn excursions(config: AssistConfig) -> (Vec<[f32; 3]>, Vec<paramix::envs::assist::Params>) {
    let config = AssistConfig {
        mode: Mode::CoOptimisation,
        ..config
    };
    let (obs, params) = episode(config, |t| if t < 100 { [1.0; 3] } else { [-1.0; 3] });
    let ex = (0..N)
        .map(|e| {
            std::array::from_fn(|j| {
                let v = (0..200).map(|t| at(&obs, t, e, SHOULDER + j));
                v.clone().fold(f32::NEG_INFINITY, f32::max) - v.fold(f32::INFINITY, f32::min)
            })
        })
        .collect();
    (ex, params)
}

#[test]
fn limit_scale_shrinks_the_human_joint_excursion_in_proportion() {
    let fixed = |l: f32| {
        with_param(
            AssistConfig::default(),
            "limit_scale",
            Dist::Fixed { value: l },
        )
    };
    let (full, _) = excursions(fixed(1.0));
    let (tenth, _) = excursions(fixed(0.1));
    let range = [190f32, 135.0, 145.0].map(f32::to_radians);
    for j in 0..3 {
        let f = full.iter().map(|e| e[j]).sum::<f32>() / N as f32;
        let t = tenth.iter().map(|e| e[j]).sum::<f32>() / N as f32;
        eprintln!(
            "joint {j}: excursion {:.1}° at full range, {:.2}° at limit_scale 0.1 (ratio {:.3})",
            f.to_degrees(),
            t.to_degrees(),
            t / f
        );
        assert!(
            (f / range[j] - 1.0).abs() < 0.02,
            "joint {j} sweeps {}° of {}°",
            f.to_degrees(),
            range[j].to_degrees()
        );
        assert!((t / f - 0.1).abs() < 0.01, "joint {j}: ratio {}", t / f);
    }
    // Under the study's Uniform(0.1, 0.75), each env's excursion is its own ℓ of the range.
    // Where the sweep runs the arm into the scripted robot's tool, the contact holds it a
    // little short of a limit: allow that in a few envs.
    let (ex, params) = excursions(AssistConfig::default().with_impairment(Impairment::Limits));
    let mut errs: Vec<f32> = ex
        .iter()
        .zip(&params)
        .map(|(e, p)| {
            let l = (p.hi[0] - p.lo[0]) / range[0];
            (0..3)
                .map(|j| (e[j] / range[j] - l).abs())
                .fold(0.0, f32::max)
        })
        .collect();
    errs.sort_by(f32::total_cmp);
    let (p95, worst) = (errs[N * 95 / 100], errs[N - 1]);
    eprintln!(
        "limits preset: |excursion/range − limit_scale| 95th percentile {p95:.4}, worst {worst:.4}"
    );
    assert!(
        p95 < 0.01 && worst < 0.05,
        "95th percentile {p95}, worst {worst}"
    );
}

/// Per env and joint, (sampled tremor amplitude a, lock-in estimate of the oscillation):
/// the mean over steps 50..200 of (−1)^t·(q_t − mean q), the tremor's sign at step t.
fn tremor_response(config: AssistConfig) -> Vec<(f32, f32)> {
    let (obs, params) = episode_with(config.with_impairment(Impairment::Tremor), |_| [0.0; 3]);
    let mut out = Vec::new();
    for (e, p) in params.iter().enumerate() {
        for j in 0..3 {
            let v: Vec<f32> = (50..200).map(|t| at(&obs, t, e, SHOULDER + j)).collect();
            let mean = v.iter().sum::<f32>() / v.len() as f32;
            let est = v
                .iter()
                .enumerate()
                .map(|(k, q)| {
                    if (50 + k) % 2 == 0 {
                        q - mean
                    } else {
                        mean - q
                    }
                })
                .sum::<f32>()
                / v.len() as f32;
            out.push((p.tremor[j], est));
        }
    }
    out
}

fn slope(pairs: &[(f32, f32)]) -> f64 {
    let sxy: f64 = pairs.iter().map(|(a, e)| (a * e) as f64).sum();
    let sxx: f64 = pairs.iter().map(|(a, _)| (a * a) as f64).sum();
    sxy / sxx
}

#[test]
fn tremor_amplitude_a_gives_a_plus_minus_a_joint_oscillation() {
    // The free arm (robot holding still at home, no contact): every joint of every env
    // oscillates ±a within 5 % (the PD follows a 5 Hz square wave to ≈ 97 %).
    let free = tremor_response(AssistConfig::default());
    let k = slope(&free);
    let worst = free
        .iter()
        .map(|(a, e)| (e - a).abs() - 0.05 * a.abs())
        .fold(f32::MIN, f32::max);
    eprintln!("tremor, free arm: oscillation / amplitude = {k:.3} over {N} envs × 3 joints, worst excess {:.3}°", worst.to_degrees());
    assert!((0.95..=1.0).contains(&k), "slope {k}");
    assert!(
        worst < 0.05f32.to_radians(),
        "an env's oscillation is off by {}° more than 5 %",
        worst.to_degrees()
    );
    // Under the scripted controller the tool rests against the arm on one half of the
    // cycle and blunts it, so the oscillation is a little smaller.
    let scripted = tremor_response(AssistConfig {
        scripted: Some(Scripted::default()),
        ..AssistConfig::default()
    });
    let ks = slope(&scripted);
    eprintln!("tremor, scripted controller: oscillation / amplitude = {ks:.3}");
    assert!((0.85..=1.0).contains(&ks) && ks < k, "slope {ks}");
}

#[test]
fn the_scripted_controller_scratches_the_unimpaired_arm_and_fewer_under_tremor() {
    let mut means = Vec::new();
    for preset in Impairment::ALL {
        let spec = ScratchSpec::new(preset, N);
        let s = fly_assist::fly_assist(&spec, &Backend::Cpu).unwrap();
        eprintln!(
            "{:>8}: {:.1} ± {:.1} scratches per episode, success {:.2}, return {:.1}",
            s.impairment, s.mean_scratches, s.std_scratches, s.success_rate, s.mean_return
        );
        assert_eq!(s.envs, N);
        means.push((preset, s));
    }
    let get = |p: Impairment| {
        means
            .iter()
            .find(|(q, _)| *q == p)
            .map(|(_, s)| s.clone())
            .unwrap()
    };
    let (none, tremor) = (get(Impairment::None), get(Impairment::Tremor));
    assert!(
        none.mean_scratches >= 25.0 && none.success_rate > 0.95,
        "unimpaired: {none:?}"
    );
    assert!(
        tremor.mean_scratches < 0.6 * none.mean_scratches,
        "tremor {} vs none {}",
        tremor.mean_scratches,
        none.mean_scratches
    );
    assert!(tremor.success_rate < none.success_rate - 0.3);
}

#[test]
fn the_scripted_controller_scores_the_same_on_gpu_and_cpu() {
    let ctx = crate::gpu_or_skip!();
    let spec = ScratchSpec::new(Impairment::General, N);
    let g = fly_assist::run_scripted(&spec, &Backend::Wgpu(ctx)).unwrap();
    let c = fly_assist::run_scripted(&spec, &Backend::Cpu).unwrap();
    let same = g
        .scratches
        .iter()
        .zip(&c.scratches)
        .filter(|(a, b)| a == b)
        .count();
    eprintln!("scripted general preset: {same} of {N} envs score the same number of scratches on GPU and CPU");
    assert!(same >= N - 5, "{same}");
    let (mg, mc) = (
        g.summary(&spec).mean_scratches,
        c.summary(&spec).mean_scratches,
    );
    assert!((mg - mc).abs() < 0.01 * mc.max(1.0), "{mg} vs {mc}");
}

#[test]
fn fly_cli_prints_one_json_summary_line() {
    let out = std::process::Command::new(crate::common::bin())
        .args([
            "fly",
            "--env",
            "assist",
            "--impairment",
            "weakness",
            "--envs",
            "64",
            "--backend",
            "cpu",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 1, "{text}");
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(v["envs"], 64);
    assert_eq!(v["impairment"], "weakness");
    assert!(v["mean_scratches"].as_f64().unwrap() > 25.0, "{v}");
    assert!(v["mean_return"].as_f64().unwrap().is_finite());
}

#[test]
fn fly_cli_rejects_an_unknown_preset() {
    let out = std::process::Command::new(crate::common::bin())
        .args([
            "fly",
            "--env",
            "assist",
            "--impairment",
            "wobbly",
            "--backend",
            "cpu",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("wobbly") && err.contains("tremor"), "{err}");
}
