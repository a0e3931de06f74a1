//! The CLI as a user runs it: exit codes, JSON on stdout, errors on stderr.

use crate::common::{assert_refused, json_line, paramix, paramix_env, stderr, stdout};

/// Whether the calling test must run its CLI on the CPU (after `no_adapter`'s SKIP line,
/// or a failure under `PARAMIX_REQUIRE_ADAPTER=1`).
macro_rules! no_adapter {
    () => {
        crate::gpu_part!().is_none()
    };
}

#[test]
fn fly_with_nominal_gains_ends_at_the_target_and_a_fault_tracks_worse() {
    let backend = if no_adapter!() { "cpu" } else { "wgpu" };
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("traj.csv");
    let o = paramix(&[
        "fly",
        "--env",
        "octorotor",
        "--json",
        "--backend",
        backend,
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json_line(&o);
    let p: Vec<f64> = v["final_position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let d = ((p[0] - 5.0).powi(2) + (p[1] - 5.0).powi(2) + p[2].powi(2)).sqrt();
    assert!(d < 0.1, "ended {d} m from (5, 5, 0)");
    assert_eq!(v["steps"], 2000);
    let nominal = v["mean_tracking_error"].as_f64().unwrap();
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert!(
        rows.starts_with("env,t,x,y,z,phi,theta,psi,w1"),
        "{}",
        &rows[..60]
    );
    assert_eq!(rows.lines().count(), 2001);

    let o = paramix(&["fly", "--fault", "3:8.0135", "--json", "--backend", backend]);
    assert!(o.status.success(), "{}", stderr(&o));
    let faulted = json_line(&o)["mean_tracking_error"].as_f64().unwrap();
    assert!(
        faulted > nominal,
        "motor 3 at 1.9 Ω: {faulted} vs nominal {nominal}"
    );
    assert!(
        !stderr(&o).contains("XDG_RUNTIME_DIR"),
        "user-facing output stays clean: {}",
        stderr(&o)
    );
}

#[test]
fn bench_prints_one_json_line_per_backend() {
    let backend = if no_adapter!() { "cpu" } else { "all" };
    let o = paramix(&[
        "bench",
        "--env",
        "octorotor",
        "--envs",
        "1024",
        "--steps",
        "20",
        "--steps-per-dispatch",
        "10",
        "--backend",
        backend,
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), if backend == "all" { 2 } else { 1 });
    for v in &lines {
        for key in [
            "env",
            "backend",
            "adapter",
            "envs",
            "steps",
            "env_steps_per_s",
        ] {
            assert!(v.get(key).is_some(), "missing {key} in {v}");
        }
        assert_eq!(v["envs"], 1024);
        assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
    }
}

/// `--filter ukf-fused` benches the env with its UKF (fused on wgpu, the twin on recorded rows
/// on the CPU) and says so in its JSON; it is refused where it does not apply.
#[test]
fn bench_with_the_fused_ukf_names_its_filter_and_refuses_other_envs() {
    let backend = if no_adapter!() { "cpu" } else { "all" };
    for env in ["octorotor", "assist"] {
        let o = paramix(&[
            "bench",
            "--env",
            env,
            "--envs",
            "256",
            "--steps",
            "20",
            "--steps-per-dispatch",
            "10",
            "--backend",
            backend,
            "--filter",
            "ukf-fused",
            "--json",
        ]);
        assert!(o.status.success(), "{env}: {}", stderr(&o));
        let lines: Vec<serde_json::Value> = stdout(&o)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), if backend == "all" { 2 } else { 1 }, "{env}");
        for v in &lines {
            assert_eq!(v["filter"], "ukf-fused", "{env}: {v}");
            assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0, "{env}: {v}");
        }
    }
    for (args, needles) in [
        (
            vec!["--filter", "bogus"],
            vec!["--filter", "bogus", "ukf-fused"],
        ),
        (
            vec!["--env", "pendulum", "--filter", "ukf-fused"],
            vec!["--filter", "pendulum"],
        ),
        (
            vec!["--filter", "ukf-fused", "--measure"],
            vec!["--measure"],
        ),
    ] {
        let mut a = vec!["bench", "--backend", "cpu", "--envs", "64", "--steps", "1"];
        a.extend(args.iter().copied());
        assert_refused(&paramix(&a), &format!("{args:?}"), &needles);
    }
}

#[test]
fn bad_input_exits_with_a_clear_message() {
    for (args, needle) in [
        (vec!["bench", "--env", "cartpole"], "unknown env `cartpole`"),
        (vec!["bench", "--envs", "0", "--backend", "cpu"], "N = 0"),
        (vec!["fly", "--fault", "9:2", "--backend", "cpu"], "9:2"),
        (vec!["fly", "--fault", "3:-1", "--backend", "cpu"], "3:-1"),
        (
            vec!["fly", "--gains", "0.5,0.1", "--backend", "cpu"],
            "four gains",
        ),
        (
            vec!["fly", "--params", "/nonexistent/p.toml", "--backend", "cpu"],
            "/nonexistent/p.toml",
        ),
    ] {
        let o = paramix(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
        assert!(stdout(&o).is_empty(), "{args:?} printed to stdout");
    }
}

#[test]
fn info_reports_the_chosen_adapter() {
    let o = paramix(&["info", "--json"]);
    let v = json_line(&o);
    if no_adapter!() {
        assert!(v["chosen"]["error"]
            .as_str()
            .unwrap()
            .contains("mesa-vulkan-drivers"));
    } else {
        assert!(o.status.success());
        assert!(v["chosen"]["adapter"]["name"].is_string(), "{v}");
    }
}

#[test]
fn fly_refuses_a_trajectory_beyond_the_binding_limit_or_the_budget_instead_of_panicking() {
    // Issue 13: these panicked in create_bind_group / create_buffer (trace buffer > limits).
    if !no_adapter!() {
        for args in [
            vec!["fly", "--envs", "1024", "--seconds", "22"],
            vec!["fly", "--seconds", "5e4"],
            vec!["fly", "--seconds", "1e6"],
        ] {
            let o = paramix(&args);
            assert_refused(
                &o,
                &format!("{args:?}"),
                &["--seconds/--envs", "binds in one buffer"],
            );
        }
    }
    // On the CPU the host budget refuses it, naming the option rather than "N = 1 envs".
    let o = paramix_env(
        &["fly", "--backend", "cpu", "--seconds", "1e6"],
        &[("PARAMIX_DEVICE_MEMORY_MIB", "1024")],
    );
    assert_refused(&o, "cpu 1e6 s", &["--seconds/--envs", "host memory budget"]);
    assert!(!stderr(&o).contains("N = 1"), "{}", stderr(&o));
    let o = paramix(&["fly", "--backend", "cpu", "--seconds", "1e9"]);
    assert_refused(&o, "cpu 1e9 s", &["--seconds", "control periods"]);
}

#[test]
fn sizes_beyond_the_host_budget_are_refused_naming_host_memory() {
    // Issue 13: the CPU runner's budget message spoke of device memory.
    let o = paramix(&[
        "bench",
        "--backend",
        "cpu",
        "--envs",
        "200000000",
        "--steps",
        "1",
    ]);
    assert_refused(&o, "bench", &["N = 200000000", "CPU runner (host memory)"]);
    assert!(!stderr(&o).contains("device memory"), "{}", stderr(&o));
    // The budget itself must leave some memory.
    let o = paramix_env(
        &["bench", "--backend", "cpu", "--envs", "16", "--steps", "1"],
        &[("PARAMIX_DEVICE_MEMORY_MIB", "0")],
    );
    assert_refused(
        &o,
        "budget 0",
        &["PARAMIX_DEVICE_MEMORY_MIB", "at least 1 MiB"],
    );
}

#[cfg(feature = "learn")]
#[test]
fn train_refuses_a_rollout_or_a_model_beyond_the_host_budget() {
    // Issue 13: a rollout buffer sized from the config was allocated unchecked (an abort).
    let dir = tempfile::tempdir().unwrap();
    for (toml, field) in [
        ("steps_per_env = 2000000000\n", "num_envs × steps_per_env"),
        ("hidden = 100000000\n", "hidden"),
    ] {
        let cfg = dir.path().join("big.toml");
        std::fs::write(&cfg, toml).unwrap();
        let out = dir.path().join("run");
        let o = paramix(&[
            "train",
            "--envs",
            "16",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_refused(&o, toml, &[field, "host memory budget"]);
    }
}

#[test]
fn unwritable_output_locations_are_refused_before_any_work() {
    // Issue 13: `experiment ftc --out /proc/ftc` ran the whole study, then failed.
    let file = tempfile::NamedTempFile::new().unwrap();
    let under_file = file.path().join("sub");
    let mut cases = vec![
        vec![
            "experiment",
            "ftc",
            "--quick",
            "--backend",
            "cpu",
            "--out",
            "/proc/ftc",
        ],
        vec!["fly", "--backend", "cpu", "--out", "/proc/paramix/traj.csv"],
        vec!["fly", "--backend", "cpu", "--out", "/tmp"],
        vec![
            "identify",
            "--backend",
            "cpu",
            "--envs",
            "4",
            "--out",
            "/proc/id",
        ],
        vec![
            "identify",
            "--backend",
            "cpu",
            "--out",
            under_file.to_str().unwrap(),
        ],
    ];
    if cfg!(feature = "learn") {
        cases.push(vec![
            "train",
            "--envs",
            "4",
            "--steps",
            "64",
            "--out",
            "/proc/run",
        ]);
    }
    for args in cases {
        let o = paramix(&args);
        let target = args.last().unwrap();
        assert_refused(&o, &format!("{args:?}"), &[target]);
        let err = stderr(&o);
        assert!(
            err.contains("not writable")
                || err.contains("not a directory")
                || err.contains("is a directory"),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn options_that_do_not_apply_to_the_env_are_refused() {
    // Issue 13: each of these was accepted and ignored.
    for (args, needles) in [
        (
            vec!["fly", "--env", "pendulum"],
            vec!["pendulum", "octorotor or assist"],
        ),
        (
            vec!["fly", "--env", "assist", "--out", "a.csv"],
            vec!["--out", "octorotor"],
        ),
        (
            vec!["fly", "--env", "assist", "--gains", "0.5,0.1,0.5,0.1"],
            vec!["--gains"],
        ),
        (
            vec!["fly", "--env", "assist", "--allocation", "pinv"],
            vec!["--allocation"],
        ),
        (
            vec!["fly", "--env", "assist", "--substeps", "3"],
            vec!["--substeps"],
        ),
        (
            vec!["fly", "--env", "octorotor", "--impairment", "tremor"],
            vec!["--impairment", "assist"],
        ),
        (
            vec!["fly", "--fault", "3:2", "--fault", "3:50"],
            vec!["motor 3", "twice"],
        ),
        (
            vec!["fly", "--env", "assist", "--seconds", "1e12"],
            vec!["--seconds"],
        ),
        // A negative gain is a value of --gains, not an unknown flag.
        (
            vec!["fly", "--gains", "-1,0.1,0.5,0.1"],
            vec!["gains", "[0.1, 1]"],
        ),
    ] {
        let mut args = args;
        args.extend(["--backend", "cpu"]);
        let o = paramix(&args);
        assert_refused(&o, &format!("{args:?}"), &needles);
        assert!(stdout(&o).is_empty(), "{args:?} printed to stdout");
    }
    assert!(!std::path::Path::new("a.csv").exists());
    // The same motor at two different times is a fault that changes: accepted.
    let o = paramix(&[
        "fly",
        "--backend",
        "cpu",
        "--seconds",
        "2",
        "--fault",
        "3:2",
        "--fault",
        "3:5@1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[cfg(feature = "learn")]
#[test]
fn a_config_naming_another_env_is_refused_with_both_names() {
    let dir = tempfile::tempdir().unwrap();
    for toml in ["env = \"octorotor\"\n", "[env]\nname = \"octorotor\"\n"] {
        let cfg = dir.path().join("x.toml");
        std::fs::write(&cfg, toml).unwrap();
        let out = dir.path().join("run");
        let o = paramix(&[
            "train",
            "--env",
            "pendulum",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_refused(&o, toml, &["`octorotor`", "`pendulum`"]);
        assert!(!out.join("checkpoint.bin").exists());
    }
}

#[cfg(feature = "learn")]
#[test]
fn a_run_directory_in_use_is_refused_naming_the_holder_and_a_stale_lock_is_taken_over() {
    // Issue 13: two `train --out race` at once both wrote the directory.
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("race");
    std::fs::create_dir_all(&run).unwrap();
    let lock = run.join(paramix::report::lock::LOCK_FILE);
    let mut holder = std::process::Command::new("sleep")
        .arg("60")
        .spawn()
        .unwrap();
    std::fs::write(&lock, format!("{}\n", holder.id())).unwrap();
    let args = [
        "train",
        "--envs",
        "4",
        "--steps",
        "64",
        "--out",
        run.to_str().unwrap(),
    ];
    let o = paramix(&args);
    holder.kill().unwrap();
    holder.wait().unwrap();
    assert_refused(&o, "locked", &["in use", &holder.id().to_string()]);
    assert!(!run.join("config.json").exists(), "the second writer wrote");
    // The holder is gone (a kill -9): its lock is stale, the run proceeds and releases it.
    let o = paramix(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(run.join("checkpoint.bin").exists());
    assert!(!lock.exists(), "lock left behind");
}

#[test]
fn no_runtime_directory_is_left_behind() {
    // Issue 13: every invocation left /tmp/paramix-runtime-<pid> (a predictable path).
    let tmp = tempfile::tempdir().unwrap();
    let backend = if no_adapter!() { "cpu" } else { "wgpu" };
    for args in [
        vec!["--help"],
        vec!["spec", "--env", "pendulum"],
        vec!["bench", "--envs", "0", "--backend", "cpu"],
        vec!["fly", "--seconds", "0.5", "--backend", backend],
    ] {
        let o = std::process::Command::new(crate::common::bin())
            .args(&args)
            .env_remove("XDG_RUNTIME_DIR")
            .env("TMPDIR", tmp.path())
            .output()
            .unwrap();
        assert!(
            !stderr(&o).contains("XDG_RUNTIME_DIR"),
            "{args:?}: {}",
            stderr(&o)
        );
        let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert!(left.is_empty(), "{args:?} left {left:?}");
    }
}

#[test]
fn messages_name_what_went_wrong() {
    // bench reports the K it used (at most --steps), not the one asked for.
    let o = paramix(&[
        "bench",
        "--backend",
        "cpu",
        "--envs",
        "16",
        "--steps",
        "5",
        "--steps-per-dispatch",
        "100",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(json_line(&o)["steps_per_dispatch"], 5);
    // An adapter name that matches nothing lists what exists instead of advising an install.
    if !no_adapter!() {
        let o = paramix(&["--adapter", "nosuch", "info", "--json"]);
        let err = json_line(&o)["chosen"]["error"]
            .as_str()
            .unwrap()
            .to_string();
        assert!(err.contains("found:") && err.contains("--adapter"), "{err}");
        assert!(!err.contains("mesa-vulkan-drivers"), "{err}");
    }
    // A parameter file that is not one is not called a config.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("p.toml");
    std::fs::write(&p, "this is not toml = = =").unwrap();
    let o = paramix(&["fly", "--backend", "cpu", "--params", p.to_str().unwrap()]);
    assert_refused(&o, "params", &[p.to_str().unwrap()]);
    assert!(!stderr(&o).contains("config"), "{}", stderr(&o));
}

#[cfg(feature = "learn")]
#[test]
fn learn_messages_name_the_key_and_refuse_an_empty_curve() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("nan.toml");
    std::fs::write(&cfg, "lr = nan\n").unwrap();
    let out = dir.path().join("run");
    let o = paramix(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_refused(&o, "lr = nan", &["`lr`", "nan"]);
    // A metrics table in which no episode ended draws nothing: an error, not an empty chart.
    let run = dir.path().join("nan_run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(
        run.join("metrics.csv"),
        "update,global_step,time_s,charts/episodic_return\n1,64,0.1,NaN\n2,128,0.2,NaN\n",
    )
    .unwrap();
    let o = paramix(&["plot", run.to_str().unwrap()]);
    assert_refused(&o, "plot NaN", &["no update with a finished episode"]);
    assert!(!run.join("learning_curve.svg").exists());
    // A file that is not a metrics table is named as what it is, not as a config.
    std::fs::write(run.join("metrics.csv"), "garbage\n").unwrap();
    let o = paramix(&["plot", run.to_str().unwrap()]);
    assert_refused(&o, "plot garbage", &["metrics.csv"]);
    assert!(!stderr(&o).contains("config"), "{}", stderr(&o));
}

/// A generated table of bad sizes and numbers for `fly`, `bench`, `train` and `eval`: every
/// one exits 2 (no panic, no abort) with a message naming the argument (or the config key or
/// N it sets), nothing on stdout, under a small memory budget.
#[test]
fn generated_bad_arguments_exit_2_naming_the_argument() {
    // A fixed-seed LCG: the same table every run, different sizes in each place.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        state >> 11
    };
    let unparsable = [
        "nan",
        "inf",
        "-inf",
        "-1",
        "abc",
        "1e-9",
        "",
        "18446744073709551616",
    ];
    let mut cases: Vec<(Vec<String>, &[&str])> = Vec::new();
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    // Integer options: unparsable values, zero, and huge sizes that pass parsing.
    let envs_names: &[&str] = &["--envs", "N = ", "num_envs"];
    for _ in 0..6 {
        let big = (1u64 << (31 + next() % 32)) + next() % 1000;
        for base in [
            s(&["fly", "--backend", "cpu", "--envs"]),
            s(&["bench", "--backend", "cpu", "--steps", "1", "--envs"]),
        ] {
            let mut a = base;
            a.push(big.to_string());
            cases.push((a, envs_names));
        }
        let mut a = s(&["train", "--steps", "64", "--envs"]);
        a.push(big.to_string());
        cases.push((a, envs_names));
    }
    for v in unparsable.iter().chain(["0"].iter()) {
        for (base, names) in [
            (s(&["fly", "--backend", "cpu", "--envs"]), envs_names),
            (s(&["bench", "--backend", "cpu", "--envs"]), envs_names),
            (
                s(&["bench", "--backend", "cpu", "--steps"]),
                &["--steps"][..],
            ),
            (
                s(&[
                    "bench",
                    "--backend",
                    "cpu",
                    "--envs",
                    "4",
                    "--steps",
                    "1",
                    "--steps-per-dispatch",
                ]),
                &["--steps-per-dispatch"][..],
            ),
            (
                s(&[
                    "bench",
                    "--backend",
                    "cpu",
                    "--envs",
                    "4",
                    "--steps",
                    "1",
                    "--substeps",
                ]),
                &["substeps"][..],
            ),
            (
                s(&["train", "--envs", "4", "--steps"]),
                &["--steps", "total_steps"][..],
            ),
            (s(&["train", "--steps", "64", "--envs"]), envs_names),
        ] {
            let mut a = base;
            a.push(v.to_string());
            cases.push((a, names));
        }
        if *v != "0" {
            let mut a = s(&["eval", "--policy", "/nonexistent", "--episodes"]);
            a.push(v.to_string());
            cases.push((a, &["--episodes"]));
        }
    }
    // Flight lengths: NaN, infinities, negatives, zero, too short, too long.
    for _ in 0..4 {
        let e = 7 + next() % 23;
        for v in [
            format!("1e{e}"),
            format!("-{}", next() % 100),
            format!("1e-{e}"),
        ] {
            cases.push((
                s(&["fly", "--backend", "cpu", "--seconds", &v]),
                &["--seconds"],
            ));
        }
    }
    for v in ["nan", "inf", "-inf", "0", "-0"] {
        cases.push((
            s(&["fly", "--backend", "cpu", "--seconds", v]),
            &["--seconds"],
        ));
    }
    let dir = tempfile::tempdir().unwrap();
    for (mut args, names) in cases {
        // `--opt=VALUE`, so that a value such as -inf is not read as a flag.
        let (v, opt) = (args.pop().unwrap(), args.pop().unwrap());
        args.push(format!("{opt}={v}"));
        if args[0] == "train" {
            args.extend(s(&["--out", dir.path().join("run").to_str().unwrap()]));
        }
        let argv: Vec<&str> = args.iter().map(|a| a.as_str()).collect();
        let o = paramix_env(&argv, &[("PARAMIX_DEVICE_MEMORY_MIB", "256")]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{argv:?}: {err}");
        assert!(!err.contains("panicked"), "{argv:?}: {err}");
        assert!(
            names.iter().any(|n| err.contains(n)),
            "{argv:?} names none of {names:?}: {err}"
        );
        assert!(stdout(&o).is_empty(), "{argv:?} printed to stdout");
    }
}

/// Issue 13: generated parameter files (names, kinds and values drawn from a fixed-seed LCG,
/// valid and invalid: unknown names and kinds, NaN, negative, huge, reversed bounds, wrong
/// types) given to `fly --params`: every file either flies (exit 0) or is refused with exit 2
/// naming the file, the parameter or the key; never a panic or an abort.
#[test]
fn generated_parameter_files_fly_or_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut pick = move |n: usize| {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) % n as u64) as usize
    };
    let names = ["r3", "r6", "mass", "r8", "nosuch"];
    let values = ["2.0", "nan", "-1.0", "0.0", "1e30", "\"x\"", "8.0", "inf"];
    let (mut flew, mut refused) = (0, 0);
    for i in 0..24 {
        let name = names[pick(names.len())];
        let (a, b) = (values[pick(values.len())], values[pick(values.len())]);
        let body = match pick(7) {
            0 => format!("[params]\n{name} = {{ kind = \"fixed\", value = {a} }}\n"),
            1 => format!("[params]\n{name} = {{ kind = \"uniform\", lo = {a}, hi = {b} }}\n"),
            2 => format!(
                "[params]\n{name} = {{ kind = \"normal\", mean = {a}, std = {b}, lo = 0.5, hi = 9.0 }}\n"
            ),
            3 => format!("[params]\n{name} = {{ kind = \"choice\", values = [{a}, {b}] }}\n"),
            4 => format!("[params]\n{name} = {{ kind = \"bogus\", value = {a} }}\n"),
            5 => format!("[table]\ncolumns = [\"{name}\"]\nrows = [[{a}], [{b}]]\n"),
            _ => format!("resample_on_reset = {a}\n"),
        };
        let path = dir.path().join(format!("p{i}.toml"));
        std::fs::write(&path, &body).unwrap();
        let o = paramix(&[
            "fly",
            "--backend",
            "cpu",
            "--envs",
            "4",
            "--seconds",
            "0.2",
            "--params",
            path.to_str().unwrap(),
        ]);
        let err = stderr(&o);
        assert!(!err.contains("panicked"), "{body}: {err}");
        match o.status.code() {
            Some(0) => flew += 1,
            Some(2) => {
                refused += 1;
                let file = format!("p{i}.toml");
                let named = [name, &file, "kind", "resample_on_reset", "columns"]
                    .iter()
                    .any(|n| err.contains(n));
                assert!(named, "{body}: the refusal names nothing: {err}");
            }
            other => panic!("{body}: exit {other:?}: {err}"),
        }
    }
    assert!(flew > 0 && refused > 0, "flew {flew}, refused {refused}");
}
