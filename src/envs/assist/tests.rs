//! Unit tests of the assist model: forward kinematics against hand-computed poses, the
//! Jacobians and gravity against finite differences, the itch sampler, reachability, the
//! human arm's statics and tremor response, configuration errors and the shader layout.

use super::model::{solve3, HumanFrame, V3, V4};
use super::*;
use crate::engine::spec::TraceSink;

fn consts() -> Consts {
    AssistConfig::default().to_consts()
}

// The tests' vector arithmetic, on the model's vectors and on arrays alike.
fn add(a: impl Into<V3>, b: impl Into<V3>) -> V3 {
    a.into() + b.into()
}
fn sub(a: impl Into<V3>, b: impl Into<V3>) -> V3 {
    a.into() - b.into()
}
fn scale(a: impl Into<V3>, s: f32) -> V3 {
    a.into() * s
}
fn dot(a: impl Into<V3>, b: impl Into<V3>) -> f32 {
    a.into().dot(b.into())
}
fn cross(a: impl Into<V3>, b: impl Into<V3>) -> V3 {
    a.into().cross(b.into())
}
fn length(a: impl Into<V3>) -> f32 {
    a.into().length()
}

fn close3(a: impl Into<V3>, b: impl Into<V3>, tol: f32) -> bool {
    let (a, b) = (a.into(), b.into());
    (0..3).all(|i| (a[i] - b[i]).abs() <= tol)
}

fn deg4(v: [f32; 4]) -> V4 {
    v.map(f32::to_radians).into()
}

fn deg3(v: [f32; 3]) -> V3 {
    v.map(f32::to_radians).into()
}

/// Distance from `p` to the segment from `a` along unit `d` of length `len`.
fn segment_distance(p: V3, a: V3, d: V3, len: f32) -> f32 {
    let t = dot(sub(p, a), d).clamp(0.0, len);
    length(sub(p, add(a, scale(d, t))))
}

/// One human sub-step with the trigonometry evaluated exactly at `q`.
fn substep(c: &Consts, p: &Params, q: V3, qstar: V3, tool: impl Into<V3>) -> V3 {
    c.human_substep(p, q, &c.human_frame(q), qstar, tool.into())
}

fn params_of(c: &Consts, xi: [f32; 5]) -> Params {
    let mut full = [0.0; MAX_PARAMS];
    full[..5].copy_from_slice(&xi);
    c.make_params(&full, &RngKey::new(0, 0, 0))
}

#[test]
fn robot_forward_kinematics_matches_hand_computed_poses() {
    let c = consts();
    // Base (−0.6, 0, 0.8), links 0.35, 0.30, 0.10.
    let cases: [([f32; 4], [f32; 3]); 5] = [
        // Stretched out along +x.
        ([0.0, 0.0, 0.0, 0.0], [0.15, 0.0, 0.8]),
        // Yawed to +y.
        ([90.0, 0.0, 0.0, 0.0], [-0.6, 0.75, 0.8]),
        // Straight up.
        ([0.0, 90.0, 0.0, 0.0], [-0.6, 0.0, 1.55]),
        // Upper link up, forearm and tool level: (0.4 out, 0.35 up).
        ([0.0, 90.0, -90.0, 0.0], [-0.2, 0.0, 1.15]),
        // Yawed to −y, upper link level, forearm up, tool level: r = 0.45, z = 0.3.
        ([-90.0, 0.0, 90.0, -90.0], [-0.6, -0.45, 1.1]),
    ];
    for (q, want) in cases {
        let got = c.robot_tool(deg4(q));
        assert!(
            close3(got, want, 1e-5),
            "q = {q:?}°: tool {got:?}, hand-computed {want:?}"
        );
        let (tool, _) = c.robot_jacobian(deg4(q));
        assert!(close3(tool, want, 1e-5), "jacobian's tool at {q:?}");
    }
}

#[test]
fn robot_jacobian_matches_finite_differences() {
    let c = consts();
    for k in 0..50u32 {
        let key = RngKey::new(5, k, 0);
        let q = V4::from(std::array::from_fn(|j| {
            c.robot_lo[j] + (c.robot_hi[j] - c.robot_lo[j]) * key.uniform(j as u32)
        }));
        let (_, cols) = c.robot_jacobian(q);
        for j in 0..4 {
            let eps = 1e-3;
            let (mut qp, mut qm) = (q, q);
            qp[j] += eps;
            qm[j] -= eps;
            let fd = scale(sub(c.robot_tool(qp), c.robot_tool(qm)), 0.5 / eps);
            assert!(
                close3(fd, cols[j], 2e-3),
                "q {q:?} column {j}: {:?} vs finite difference {fd:?}",
                cols[j]
            );
        }
    }
}

#[test]
fn human_forward_kinematics_matches_hand_computed_poses() {
    let c = consts();
    let s = [-0.2, -0.25, 0.95];
    let (l1, l2) = (0.279, 0.257);
    let (sin30, cos30) = (0.5f32, 0.75f32.sqrt());
    let cases: [([f32; 3], [f32; 3], [f32; 3]); 4] = [
        // Resting pose: upper arm 30° forward of vertical in the y–z plane, forearm level.
        (
            [30.0, 0.0, 60.0],
            [s[0], s[1] + l1 * sin30, s[2] - l1 * cos30],
            [s[0], s[1] + l1 * sin30 + l2, s[2] - l1 * cos30],
        ),
        // Hanging straight down.
        (
            [0.0, 0.0, 0.0],
            [s[0], s[1], s[2] - l1],
            [s[0], s[1], s[2] - l1 - l2],
        ),
        // Raised forward and yawed 90° (towards −x), elbow straight.
        (
            [90.0, 90.0, 0.0],
            [s[0] - l1, s[1], s[2]],
            [s[0] - l1 - l2, s[1], s[2]],
        ),
        // Upper arm forward, forearm straight up.
        (
            [90.0, 0.0, 90.0],
            [s[0], s[1] + l1, s[2]],
            [s[0], s[1] + l1, s[2] + l2],
        ),
    ];
    for (q, elbow, wrist) in cases {
        let f = c.human_frame(deg3(q));
        assert!(
            close3(f.elbow, elbow, 1e-5),
            "q {q:?}: elbow {:?} vs {elbow:?}",
            f.elbow
        );
        assert!(
            close3(f.wrist, wrist, 1e-5),
            "q {q:?}: wrist {:?} vs {wrist:?}",
            f.wrist
        );
        // The pitch axis is horizontal and normal to both limbs.
        assert!(f.lat[2] == 0.0 && dot(f.lat, f.d1).abs() < 1e-6 && dot(f.lat, f.d2).abs() < 1e-6);
    }
}

/// Potential energy of the limbs (point masses at the midpoints) at pose `q`.
fn potential(c: &Consts, q: V3) -> f64 {
    let h = HumanArm::default();
    let f = c.human_frame(q);
    let mid1 = add(c.shoulder, scale(f.d1, 0.5 * c.upper_len));
    let mid2 = add(f.elbow, scale(f.d2, 0.5 * c.fore_len));
    h.gravity as f64 * (h.masses[0] as f64 * mid1[2] as f64 + h.masses[1] as f64 * mid2[2] as f64)
}

#[test]
fn gravity_torque_is_the_negative_gradient_of_the_potential() {
    let c = consts();
    for q in [
        [30.0, 0.0, 60.0],
        [80.0, 40.0, 20.0],
        [-20.0, -30.0, 120.0],
        [120.0, 10.0, 45.0],
    ] {
        let q = deg3(q);
        let f = c.human_frame(q);
        let tau = c.gravity(&f, 1.0);
        for j in 0..3 {
            let eps = 1e-3;
            let (mut qp, mut qm) = (q, q);
            qp[j] += eps;
            qm[j] -= eps;
            let fd = -(potential(&c, qp) - potential(&c, qm)) / (2.0 * eps as f64);
            assert!(
                (tau[j] as f64 - fd).abs() < 2e-3,
                "q {q:?} joint {j}: τ {} vs −∂V/∂q {fd}",
                tau[j]
            );
        }
    }
    // At rest the shoulder carries ≈ 5.3 N·m and the elbow ≈ 1.9 N·m.
    let g = c.gravity(&c.human_frame(c.rest), 1.0);
    assert!(
        (g[0] + 5.312).abs() < 0.01 && (g[2] + 1.891).abs() < 0.01,
        "{g:?}"
    );
}

#[test]
fn contact_directions_are_the_gradient_of_the_depth() {
    let c = consts();
    let q = c.rest;
    let f0 = c.human_frame(q);
    // Tool tips pressing on the upper arm and on the forearm from several sides.
    let tips = [
        add(add(c.shoulder, scale(f0.d1, 0.15)), scale(f0.lat, -0.045)),
        add(add(f0.elbow, scale(f0.d2, 0.12)), [0.0, 0.0, 0.035]),
        add(
            add(f0.elbow, scale(f0.d2, 0.2)),
            scale([-1.0, 0.0, -1.0], 0.03),
        ),
    ];
    let depth = |q: V3, p: V3| {
        let f = c.human_frame(q);
        let t1 = c.touch(p, c.shoulder, f.d1, c.upper_len, c.upper_radius);
        let t2 = c.touch(p, f.elbow, f.d2, c.fore_len, c.fore_radius);
        (t1.depth, t2.depth)
    };
    for p in tips {
        let f = c.human_frame(q);
        let t1 = c.touch(p, c.shoulder, f.d1, c.upper_len, c.upper_radius);
        let t2 = c.touch(p, f.elbow, f.d2, c.fore_len, c.fore_radius);
        let (g1, g2) = c.contact_dirs(&f, &t1, &t2);
        for j in 0..3 {
            let eps = 1e-3;
            let (mut qp, mut qm) = (q, q);
            qp[j] += eps;
            qm[j] -= eps;
            let (p1, p2) = depth(qp, p);
            let (m1, m2) = depth(qm, p);
            let (fd1, fd2) = ((p1 - m1) / (2.0 * eps), (p2 - m2) / (2.0 * eps));
            if t1.depth > 0.0 {
                assert!(
                    (g1[j] - fd1).abs() < 2e-3,
                    "tip {p:?}, upper arm, joint {j}: g {} vs {fd1}",
                    g1[j]
                );
            }
            if t2.depth > 0.0 {
                assert!(
                    (g2[j] - fd2).abs() < 2e-3,
                    "tip {p:?}, forearm, joint {j}: g {} vs {fd2}",
                    g2[j]
                );
            }
        }
        assert!(
            t1.depth > 0.0 || t2.depth > 0.0,
            "tip {p:?} touches nothing"
        );
    }
}

#[test]
fn solve3_inverts_a_random_system() {
    let key = RngKey::new(9, 0, 0);
    let m: [V3; 3] = std::array::from_fn(|i| {
        V3::from(std::array::from_fn(|j| {
            key.normal((3 * i + j) as u32) + if i == j { 3.0 } else { 0.0 }
        }))
    });
    let x = [0.3, -1.2, 2.0];
    let b = add(add(scale(m[0], x[0]), scale(m[1], x[1])), scale(m[2], x[2]));
    let got = solve3(m[0], m[1], m[2], b);
    assert!(close3(got, x, 1e-5), "{got:?} vs {x:?}");
}

/// Points that were drawn by the sampler, each as (state, frame).
fn sampled(c: &Consts, n: u32, q: V3) -> Vec<(State, HumanFrame)> {
    let p = params_of(c, [1.0, 1.0, 0.0, 0.0, 0.0]);
    (0..n)
        .map(|i| {
            let mut s = c.reset(&p, &RngKey::new(3, i, i % 7), false);
            s.hq = q.into();
            (s, c.human_frame(q))
        })
        .collect()
}

#[test]
fn every_sampled_itch_lies_on_its_capsule_surface_and_faces_the_robot() {
    let c = consts();
    let mut fore = 0;
    for q in [
        c.rest,
        deg3([70.0, 30.0, 100.0]),
        deg3([-10.0, -40.0, 10.0]),
    ] {
        for (s, f) in sampled(&c, 5000, q) {
            let (itch, n) = c.itch_world(&f, &s);
            let (o, d, r) = if s.itch_limb > 0.5 {
                (f.elbow, f.d2, c.fore_radius)
            } else {
                (c.shoulder, f.d1, c.upper_radius)
            };
            let len = if s.itch_limb > 0.5 {
                c.fore_len
            } else {
                c.upper_len
            };
            let dist = segment_distance(itch, o, d, len);
            assert!(
                (dist - r).abs() < 1e-5,
                "itch {itch:?} is {dist} m from its limb's axis, radius {r}"
            );
            let along = dot(sub(itch, o), d) / len;
            assert!((0.15 - 1e-5..=0.9 + 1e-5).contains(&along), "along {along}");
            assert!(
                (length(n) - 1.0).abs() < 1e-5 && dot(n, d).abs() < 1e-5,
                "normal {n:?} is not a unit radial"
            );
            assert!(
                dot(n, f.lat) <= 1e-6,
                "itch normal {n:?} faces away from the robot"
            );
            // Outward: a point a little further along the normal is outside the capsule.
            assert!(segment_distance(add(itch, scale(n, 0.01)), o, d, len) > r);
            fore += (s.itch_limb > 0.5) as u32;
        }
    }
    let share = fore as f32 / 15000.0;
    assert!(
        (share - 0.41).abs() < 0.02,
        "forearm share {share}, expected its area share 0.41"
    );
}

/// Damped least squares on the robot's joint angles from home to `goal`, clamped to the
/// joint limits at every iteration; returns the final tool position.
fn solve_ik(c: &Consts, goal: V3) -> (V4, V3) {
    let mut q = c.robot_home;
    for _ in 0..400 {
        let (tool, j) = c.robot_jacobian(q);
        let err = sub(goal, tool);
        let l2 = 1e-4;
        let outer = |k: usize| {
            add(
                add(
                    add(scale(j[0], j[0][k]), scale(j[1], j[1][k])),
                    scale(j[2], j[2][k]),
                ),
                scale(j[3], j[3][k]),
            )
        };
        let y = solve3(
            add(outer(0), [l2, 0.0, 0.0]),
            add(outer(1), [0.0, l2, 0.0]),
            add(outer(2), [0.0, 0.0, l2]),
            err,
        );
        for k in 0..4 {
            q[k] = (q[k] + 0.5 * dot(j[k], y)).clamp(c.robot_lo[k], c.robot_hi[k]);
        }
    }
    (q, c.robot_tool(q))
}

#[test]
fn the_tool_reaches_every_itch_of_the_resting_pose() {
    let c = consts();
    for (s, f) in sampled(&c, 2000, c.rest) {
        let (itch, n) = c.itch_world(&f, &s);
        // Where the scripted controller presses: the tool sphere 3 mm into the skin.
        let goal = add(itch, scale(n, c.tool_radius - 0.003));
        let (q, tool) = solve_ik(&c, goal);
        assert!(
            length(sub(tool, goal)) < 1e-3,
            "itch {itch:?}: IK stops {} m away at q {q:?}",
            length(sub(tool, goal))
        );
        for (k, qk) in q.to_array().iter().enumerate() {
            assert!(*qk >= c.robot_lo[k] && *qk <= c.robot_hi[k]);
        }
    }
}

#[test]
fn an_unreachable_point_is_reported_as_unreachable() {
    // The IK check above can fail: a point beyond the 0.75 m reach is not reached.
    let c = consts();
    let goal = add(c.base, [0.0, 0.9, 0.0]);
    let (_, tool) = solve_ik(&c, goal);
    assert!(length(sub(tool, goal)) > 0.1);
}

/// The human arm's pose after `steps` sub-steps toward rest, with the tool far away.
fn settle(c: &Consts, p: &Params, steps: usize) -> V3 {
    let far = [5.0, 5.0, 5.0];
    let mut q = c.rest;
    for _ in 0..steps {
        q = substep(c, p, q, c.rest, far);
    }
    q
}

#[test]
fn weakness_lets_the_arm_sag_under_gravity() {
    let c = consts();
    let sag = |s: f32| {
        let q = settle(&c, &params_of(&c, [s, 1.0, 0.0, 0.0, 0.0]), 500);
        [
            (c.rest[0] - q[0]).to_degrees(),
            (c.rest[2] - q[2]).to_degrees(),
        ]
    };
    let full = sag(1.0);
    assert!(
        full[0].abs() < 2.0 && full[1].abs() < 2.0,
        "strength 1 sags {full:?}°"
    );
    let weak = sag(0.25);
    assert!(
        (12.0..=25.0).contains(&weak[0]) && (15.0..=30.0).contains(&weak[1]),
        "strength 0.25 sags {weak:?}°"
    );
    let weakest = sag(0.05);
    assert!(
        weakest[0] > weak[0] + 5.0 && weakest[1] > weak[1] + 10.0,
        "strength 0.05 sags {weakest:?}°"
    );
    // The yaw joint carries no gravity load.
    let q = settle(&c, &params_of(&c, [0.05, 1.0, 0.0, 0.0, 0.0]), 500);
    assert!((q[1] - c.rest[1]).abs() < 1e-6);
}

#[test]
fn weakness_slows_the_arm() {
    // Sub-steps to cover 90 % of the response to a 10° step of the shoulder-yaw target (the
    // joint without a gravity load, whose restoring pull would otherwise add stiffness).
    let c = consts();
    let rise = |s: f32| {
        let p = params_of(&c, [s, 1.0, 0.0, 0.0, 0.0]);
        let qstar = add(c.rest, [0.0, 10f32.to_radians(), 0.0]);
        let base = settle(&c, &p, 500);
        let mut fin = base;
        for _ in 0..500 {
            fin = substep(&c, &p, fin, qstar, [5.0; 3]);
        }
        let mut q = base;
        (1..200).find(|_| {
            q = substep(&c, &p, q, qstar, [5.0; 3]);
            q[1] - base[1] >= 0.9 * (fin[1] - base[1])
        })
    };
    let (fast, slow) = (rise(1.0).unwrap(), rise(0.25).unwrap());
    assert!(
        slow >= 2 * fast,
        "strength 0.25 rises in {slow} sub-steps, strength 1 in {fast}"
    );
}

#[test]
fn limit_scale_shrinks_the_joint_ranges_about_rest() {
    let c = consts();
    let full = params_of(&c, [1.0, 1.0, 0.0, 0.0, 0.0]);
    let tenth = params_of(&c, [1.0, 0.1, 0.0, 0.0, 0.0]);
    for j in 0..3 {
        let (rf, rt) = (full.hi[j] - full.lo[j], tenth.hi[j] - tenth.lo[j]);
        assert!((rf - (c.human_hi[j] - c.human_lo[j])).abs() < 1e-6);
        assert!((rt / rf - 0.1).abs() < 1e-5, "joint {j}: {rt} of {rf}");
        assert!(tenth.lo[j] <= c.rest[j] && c.rest[j] <= tenth.hi[j]);
    }
    // The joint itself stops at the scaled limit however hard it is driven.
    let mut q = c.rest;
    for _ in 0..200 {
        q = substep(&c, &tenth, q, add(c.rest, [2.0, 2.0, 2.0]), [5.0; 3]);
    }
    assert!(close3(q, tenth.hi, 1e-6), "{q:?} vs {:?}", tenth.hi);
}

#[test]
fn tremor_amplitude_a_gives_a_plus_minus_a_oscillation() {
    let c = consts();
    let a = [4f32.to_radians(), -6f32.to_radians(), 3f32.to_radians()];
    let p = params_of(&c, [1.0, 1.0, a[0], a[1], a[2]]);
    let far = [5.0; 3];
    let mut q = c.rest;
    let mut ends = Vec::new();
    for step in 0..40u32 {
        let sign = if step % 2 == 0 { 1.0 } else { -1.0 };
        let qstar = add(c.rest, scale(p.tremor, sign));
        for _ in 0..c.substeps {
            q = substep(&c, &p, q, qstar, far);
        }
        ends.push((sign, q));
    }
    for j in 0..3 {
        // Lock-in estimate over the last 20 steps: mean of sign·(q − rest).
        let est: f32 = ends[20..]
            .iter()
            .map(|(s, q)| s * (q[j] - c.rest[j]))
            .sum::<f32>()
            / 20.0;
        assert!(
            (est - a[j]).abs() < 0.1 * a[j].abs(),
            "joint {j}: oscillation ±{} vs tremor ±{}",
            est.to_degrees(),
            a[j].to_degrees()
        );
    }
}

#[test]
fn the_arm_stays_bounded_under_a_deep_tool_push() {
    // The implicit contact keeps a 1000 N/m spring on the light arm stable: a tool driven
    // 3 cm into the forearm pushes it away smoothly instead of blowing up.
    let c = consts();
    let p = params_of(&c, [0.25, 1.0, 0.0, 0.0, 0.0]);
    let f0 = c.human_frame(c.rest);
    let tool = add(
        add(f0.elbow, scale(f0.d2, 0.2)),
        [0.0, 0.0, 0.033 + 0.01 - 0.03],
    );
    let mut q = c.rest;
    let mut prev_depth = f32::INFINITY;
    for _ in 0..200 {
        q = substep(&c, &p, q, c.rest, tool);
        assert!(q.to_array().iter().all(|x| x.is_finite()));
        let f = c.human_frame(q);
        let d = c
            .touch(tool, f.elbow, f.d2, c.fore_len, c.fore_radius)
            .depth;
        assert!(
            d <= prev_depth + 1e-4,
            "penetration grew from {prev_depth} to {d}"
        );
        prev_depth = d;
    }
    assert!(prev_depth < 0.01, "still {prev_depth} m deep");
}

#[test]
fn the_scripted_controller_scratches_an_unimpaired_arm() {
    let c = AssistConfig {
        scripted: Some(Scripted::default()),
        ..AssistConfig::default()
    }
    .to_consts();
    let p = params_of(&c, [1.0, 1.0, 0.0, 0.0, 0.0]);
    let mut scratches = 0.0;
    for i in 0..20 {
        let key = RngKey::new(1, i, 0);
        let mut s = c.reset(&p, &key, false);
        for _ in 0..c.max_steps {
            scratches += c
                .step(&p, &mut s, &[0.0; MAX_ACTION], &key, &mut TraceSink::off())
                .metric;
        }
    }
    assert!(
        scratches / 20.0 >= 25.0,
        "{} scratches per episode",
        scratches / 20.0
    );
}

#[test]
fn a_still_tool_in_contact_scratches_once() {
    // Rubbing is needed: a tool resting on the itch counts the first touch only.
    let c = consts();
    let p = params_of(&c, [1.0, 1.0, 0.0, 0.0, 0.0]);
    let key = RngKey::new(2, 0, 0);
    let mut s = c.reset(&p, &key, false);
    let f = c.human_frame(s.hq.into());
    let (itch, n) = c.itch_world(&f, &s);
    let (q, _) = solve_ik(&c, add(itch, scale(n, c.tool_radius - 0.002)));
    s.rq = q.into();
    s.rt = q.into();
    s.tool = c.robot_tool(q).into();
    let mut count = 0.0;
    for _ in 0..50 {
        count += c
            .step(&p, &mut s, &[0.0; MAX_ACTION], &key, &mut TraceSink::off())
            .metric;
    }
    assert_eq!(count, 1.0);
    assert!(
        s.f_target > 0.5 && s.f_target < 10.0,
        "force {}",
        s.f_target
    );
}

#[test]
fn too_hard_a_press_does_not_scratch_and_is_penalised() {
    let c = consts();
    let p = params_of(&c, [1.0, 1.0, 0.0, 0.0, 0.0]);
    let key = RngKey::new(2, 1, 0);
    let mut s = c.reset(&p, &key, false);
    let f = c.human_frame(s.hq.into());
    let (itch, n) = c.itch_world(&f, &s);
    // 2.5 cm deep: the arm yields, but the force stays above 10 N for the first step.
    let (q, _) = solve_ik(&c, add(itch, scale(n, c.tool_radius - 0.025)));
    s.rq = q.into();
    s.rt = q.into();
    s.tool = c.robot_tool(q).into();
    let out = c.step(&p, &mut s, &[0.0; MAX_ACTION], &key, &mut TraceSink::off());
    assert!(s.f_target >= 10.0, "force {}", s.f_target);
    assert_eq!(out.metric, 0.0);
    let dist = length(sub(s.itch, s.tool));
    let expected = -dist - 0.05 * (s.f_target - 10.0);
    assert!(
        (out.reward - expected).abs() < 1e-4,
        "reward {} vs {expected}",
        out.reward
    );
}

#[test]
fn episodes_truncate_after_200_steps() {
    let c = consts();
    let p = params_of(&c, [1.0, 1.0, 0.0, 0.0, 0.0]);
    let key = RngKey::new(0, 0, 0);
    let mut s = c.reset(&p, &key, false);
    for t in 1..=200 {
        let out = c.step(
            &p,
            &mut s,
            &[0.3, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
            &key,
            &mut TraceSink::off(),
        );
        assert!(!out.terminated);
        assert_eq!(out.truncated, t == 200);
        assert_eq!(out.inner_steps, 5);
    }
}

#[test]
fn observation_is_robot_relative() {
    let c = consts();
    let p = params_of(&c, [1.0, 1.0, 0.0, 0.0, 0.0]);
    let s = c.reset(&p, &RngKey::new(0, 3, 0), false);
    let mut o = [0.0; OBS_DIM];
    c.observe(&s, &mut o);
    assert!(close3([o[0], o[1], o[2]], sub(s.tool, c.base), 0.0));
    assert!(close3([o[3], o[4], o[5]], sub(s.tool, s.itch), 0.0));
    assert!(close3([o[6], o[7], o[8]], sub(s.itch, c.base), 0.0));
    assert_eq!(&o[9..13], &c.robot_home);
    assert_eq!(&o[13..16], &c.rest);
    // The home pose is clear of the arm.
    assert_eq!((o[16], o[17]), (0.0, 0.0));
}

#[test]
fn presets_parse_and_bad_names_are_errors() {
    for p in Impairment::ALL {
        assert_eq!(p.as_str().parse::<Impairment>().unwrap(), p);
    }
    let e = "shaky".parse::<Impairment>().unwrap_err().to_string();
    assert!(e.contains("shaky") && e.contains("tremor"), "{e}");
    let set = Impairment::General.param_set();
    assert!(set.dists().iter().all(|d| !matches!(d, Dist::Fixed { .. })));
    let set = Impairment::None.param_set();
    assert_eq!(set.dists()[0], Dist::Fixed { value: 1.0 });
}

#[test]
fn invalid_configs_name_the_field() {
    let mut c = AssistConfig::default();
    c.human.upper[1] = -0.01;
    assert!(Assist::new(c)
        .unwrap_err()
        .to_string()
        .contains("human.upper[1]"));
    let mut c = AssistConfig::default();
    c.robot.home_deg[1] = 130.0;
    let e = Assist::new(c).unwrap_err().to_string();
    assert!(e.contains("robot.home_deg") && e.contains("130"), "{e}");
    let e = Assist::new(AssistConfig {
        substeps: 0,
        ..AssistConfig::default()
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("substeps"), "{e}");
    let e = Assist::new(AssistConfig {
        action_noise_std: f32::NAN,
        ..AssistConfig::default()
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("action_noise_std"), "{e}");
    let e = Assist::new(AssistConfig {
        itch_along: [0.8, 0.2],
        ..AssistConfig::default()
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("itch_along"), "{e}");
    let e = Impairment::None
        .param_set()
        .with("strength", Dist::Fixed { value: -1.0 })
        .unwrap_err()
        .to_string();
    assert!(e.contains("strength"), "{e}");
}

#[test]
fn action_dims_follow_the_mode() {
    let robot = Assist::new(AssistConfig::default()).unwrap();
    assert_eq!(robot.spec().action_dim(), 4);
    let coop = Assist::new(AssistConfig {
        mode: Mode::CoOptimisation,
        ..AssistConfig::default()
    })
    .unwrap();
    let spec = coop.spec();
    assert_eq!(spec.action_dim(), 7);
    assert_eq!(spec.obs_dim(), OBS_DIM);
    assert_eq!(spec.trace.len(), TRACE_DIM);
    assert_eq!(spec.params.len(), 5);
}

#[test]
fn shader_layout_matches_the_rust_structs() {
    use crate::gpu::{shader, wgsl};
    for cfg in [
        AssistConfig::default(),
        AssistConfig {
            mode: Mode::CoOptimisation,
            scripted: Some(Scripted::default()),
            action_noise_std: 0.1,
            ..AssistConfig::default()
        },
    ] {
        let model = Assist::new(cfg).unwrap();
        let spec = model.spec();
        let consts = format!(
            "{}\n{}",
            wgsl::runner_consts(&wgsl::RunnerConsts {
                action_dim: spec.action_dim(),
                obs_dim: spec.obs_dim(),
                num_params: 5,
                tracing: true,
                measure_dim: spec.measure_dim(),
                measuring: true,
                measure_sigma: vec![0.01; spec.measure_dim()],
            }),
            model.wgsl_consts()
        );
        let src = shader::compose(&WGSL, &consts, None).unwrap();
        let module = shader::validate("assist", &src).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            shader::struct_size(&module, "State"),
            Some(std::mem::size_of::<State>() as u32)
        );
        assert_eq!(
            shader::struct_size(&module, "Params"),
            Some(std::mem::size_of::<Params>() as u32)
        );
    }
    assert!(std::mem::size_of::<State>() + std::mem::size_of::<Params>() <= 200);
}

#[test]
fn the_polynomial_cosine_and_sine_are_within_one_f32_step_of_f64() {
    use super::model::cos_sin;
    let mut worst = 0.0f64;
    for i in 0..=400_000u32 {
        let a = -100.0 + 200.0 * i as f32 / 400_000.0;
        let (c, s) = cos_sin(a);
        let x = a as f64;
        worst = worst.max((c as f64 - x.cos()).abs().max((s as f64 - x.sin()).abs()));
    }
    // One f32 step of 1 (2⁻²³ = 1.19e-7; measured 8.2e-8).
    assert!(worst <= 1.19e-7, "worst {worst:e}");
    // Exact where it must be, and even/odd in a.
    assert_eq!(cos_sin(0.0), (1.0, 0.0));
    for a in [0.3f32, 1.2, 2.9, 4.4, 7.0] {
        let ((c, s), (cn, sn)) = (cos_sin(a), cos_sin(-a));
        assert!((c - cn).abs() <= 1.2e-7 && (s + sn).abs() <= 1.2e-7, "{a}");
    }
}

#[test]
fn rotated_trigonometry_matches_sin_and_cos() {
    use super::model::Trig;
    for k in 0..2000u32 {
        let key = RngKey::new(4, k, 0);
        let a = V4::from(std::array::from_fn(|j| 6.0 * key.uniform(j as u32) - 3.0));
        let big = k % 2 == 0;
        let d = V4::from(std::array::from_fn(|j| {
            (2.0 * key.uniform(10 + j as u32) - 1.0) * if big { 1.0 } else { 0.05 }
        }));
        let got = Trig::of(a).rotate(d);
        let want = Trig::of(V4::from(std::array::from_fn(|j| a[j] + d[j])));
        let tol = if big { 1e-6 } else { 3e-7 };
        for j in 0..4 {
            assert!(
                (got.c[j] - want.c[j]).abs() < tol && (got.s[j] - want.s[j]).abs() < tol,
                "angle {} + {}: {got:?} vs {want:?}",
                a[j],
                d[j]
            );
        }
    }
}

#[test]
fn the_robot_series_is_cut_to_its_speed_limit_without_losing_accuracy() {
    use super::model::{series_for, Trig, COS_SERIES, SIN_SERIES};
    // Default: 2 rad/s × 0.02 s, so the cumulative pitch moves ≤ 0.12 rad per sub-step.
    let c = consts();
    assert_eq!(c.robot_cos, [-0.5, 1.0 / 24.0, 0.0, 0.0]);
    assert_eq!(c.robot_sin, [-1.0 / 6.0, 1.0 / 120.0, 0.0, 0.0]);
    // At the validated limit (0.5 rad per joint and sub-step) the whole series.
    assert_eq!(series_for(1.5), (COS_SERIES, SIN_SERIES));
    for (i, bound) in [0.004f32, 0.03, 0.12, 0.3, 0.7, 1.0]
        .into_iter()
        .enumerate()
    {
        let (cc, ss) = series_for(bound);
        for k in 0..500u32 {
            let key = RngKey::new(5, k, i as u32);
            let a = V4::from(std::array::from_fn(|j| 6.0 * key.uniform(j as u32) - 3.0));
            let d = V4::from(std::array::from_fn(|j| {
                (2.0 * key.uniform(10 + j as u32) - 1.0) * bound
            }));
            let (cut, full) = (Trig::of(a).rotate_with(d, cc, ss), Trig::of(a).rotate(d));
            for j in 0..4 {
                // Two f32 steps near 1: what the two evaluation orders' rounding can differ by.
                assert!(
                    (cut.c[j] - full.c[j]).abs() <= 1.2e-7
                        && (cut.s[j] - full.s[j]).abs() <= 1.2e-7,
                    "bound {bound}, angle {} + {}: {cut:?} vs {full:?}",
                    a[j],
                    d[j]
                );
            }
        }
    }
}

#[test]
fn a_step_with_rotated_trigonometry_matches_exact_sub_steps() {
    // A tremor step (±0.3 rad jumps of the target) with the tool pressing on the arm: the
    // shader's carried trigonometry against sin/cos evaluated at every sub-step.
    let c = consts();
    let p = params_of(&c, [0.6, 1.0, 0.3, -0.3, 0.3]);
    let f0 = c.human_frame(c.rest);
    let tool = add(add(f0.elbow, scale(f0.d2, 0.15)), [0.0, 0.0, 0.035]);
    let (mut q, mut t) = (c.rest, c.human_trig(c.rest));
    let mut exact = c.rest;
    for step in 0..20 {
        let qstar = add(
            c.rest,
            scale(p.tremor, if step % 2 == 0 { 1.0 } else { -1.0 }),
        );
        t = c.human_trig(q);
        for _ in 0..5 {
            (q, t) = c.human_advance(&p, q, &t, qstar, tool);
            exact = substep(&c, &p, exact, qstar, tool);
        }
        assert!(close3(q, exact, 1e-5), "step {step}: {q:?} vs {exact:?}");
    }
    let direct = c.human_trig(q);
    assert!(
        (0..3).all(|j| (t.c[j] - direct.c[j]).abs() < 1e-5 && (t.s[j] - direct.s[j]).abs() < 1e-5)
    );
}

#[test]
fn cross_is_right_handed() {
    assert_eq!(cross([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
}

/// The UKF's contact-free sub-step gives the env's sub-step with the tool far away, to the
/// bit, over random poses, targets and parameters (limits clamping included).
#[test]
fn the_contact_free_sub_step_is_the_sub_step_without_contact() {
    let c = consts();
    for k in 0..2000u32 {
        let key = RngKey::new(9, k, 0);
        let u = |j: u32| key.uniform(j);
        let mut xi = [0.0f32; MAX_PARAMS];
        xi[0] = 0.05 + 1.5 * u(0);
        xi[1] = 0.1 + 0.9 * u(1);
        for j in 0..3 {
            xi[2 + j] = 0.3 * (u(2 + j as u32) - 0.5);
        }
        let p = c.make_params(&xi, &key);
        let q = V3::from(std::array::from_fn(|j| {
            c.human_lo[j] + (c.human_hi[j] - c.human_lo[j]) * u(10 + j as u32)
        }));
        let qstar = V3::from(std::array::from_fn(|j| q[j] + 0.6 * (u(20 + j as u32) - 0.5)));
        let t = c.human_trig(q);
        assert_eq!(
            c.human_free_advance(&p, q, &t, qstar),
            c.human_advance(&p, q, &t, qstar, V3::splat(model::FAR)),
            "draw {k}"
        );
    }
}
