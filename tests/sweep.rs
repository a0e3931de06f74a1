//! Sweeps (issue 12): every point's result depends only on its index (shards of any K merge
//! to the unsharded file, bit for bit), resume after a kill, merge's refusals, bad sweep
//! files, the CLI, and — with a cluster (`PARAMIX_SLURM=1`, see
//! `scripts/slurm-localhost.sh`) — a real Slurm job array.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use paramix::engine::rng::{streams, RngKey};
use paramix::engine::Backend;
use paramix::sweep::{self, Shard, Sweep};
use paramix::Dist;

use crate::common::{assert_refused, json_line, paramix, paramix_env, stderr};

/// An octorotor sweep: a 3 × 5 fault grid, two 1 s flights per point under a random plant
/// mass (so every env's draws matter), `chunk_points` points per chunk.
fn octo_sweep(seed: u64, chunk_points: usize) -> String {
    format!(
        r#"
name = "octo_small"
episodes = 2
seed = {seed}
chunk_points = {chunk_points}
metrics = ["tracking_error", "tracking_error_std", "return", "settling_time", "terminated_fraction"]

[env]
name = "octorotor"
episode_seconds = 1.0
[env.params.params]
mass = {{ kind = "uniform", lo = 1.8, hi = 2.2 }}

[actor]
kind = "fixed"

[[grid]]
param = "r5"
values = [1.0, 4.0, 8.0]
[[grid]]
param = "r6"
lo = 1.0
hi = 10.0
n = 5
"#
    )
}

/// `paramix sweep ARGS` (split at spaces: the temp paths have none) with `vars` set.
fn sweep_cli(args: &str, vars: &[(&str, &str)]) -> std::process::Output {
    let mut v = vec!["sweep"];
    v.extend(args.split_whitespace());
    paramix_env(&v, vars)
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn load(dir: &Path, name: &str, text: &str) -> Sweep {
    Sweep::load(&write(dir, name, text)).unwrap()
}

/// Runs every shard of K into `dir` and merges them; returns results.csv.
fn run_sharded(sweep: &Sweep, dir: &Path, k: usize, backend: &Backend) -> String {
    for i in 0..k {
        sweep::run(
            sweep,
            dir,
            Shard::new(i, k).unwrap(),
            backend,
            &mut |_, _| {},
        )
        .unwrap();
    }
    if k > 1 {
        sweep::merge(dir, None).unwrap();
    }
    std::fs::read_to_string(dir.join("results.csv")).unwrap()
}

fn column(csv: &str, name: &str) -> Vec<String> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let j = header.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| l.split(',').nth(j).unwrap().to_string())
        .collect()
}

#[test]
fn shards_of_any_k_merge_to_the_unsharded_result_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = load(tmp.path(), "s.toml", &octo_sweep(3, 2));
    assert_eq!((sweep.plan.points, sweep.plan.chunks()), (15, 8));
    let cpu = Backend::Cpu;
    let one = run_sharded(&sweep, &tmp.path().join("k1"), 1, &cpu);
    assert_eq!(one.lines().count(), 16, "{one}");
    assert!(one.starts_with(
        "point,r5,r6,tracking_error,tracking_error_std,return,settling_time,terminated_fraction\n"
    ));
    for k in [3, 7] {
        let merged = run_sharded(&sweep, &tmp.path().join(format!("k{k}")), k, &cpu);
        assert_eq!(merged, one, "K = {k}");
    }
    // The numbers are the physics': faults change the error, the random mass makes the two
    // flights of a point differ, and another seed gives other draws.
    let te: Vec<f64> = column(&one, "tracking_error")
        .iter()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(te.iter().any(|v| (v - te[0]).abs() > 1e-4), "{te:?}");
    assert!(column(&one, "tracking_error_std")
        .iter()
        .all(|v| v.parse::<f64>().unwrap() > 0.0));
    let other = load(tmp.path(), "s2.toml", &octo_sweep(4, 2));
    let two = run_sharded(&other, &tmp.path().join("seed4"), 1, &cpu);
    assert_ne!(two, one);
    // The same on the wgpu runner (fewer, larger chunks).
    let Some(ctx) = crate::gpu_part!() else {
        return;
    };
    let gpu = Backend::Wgpu(ctx);
    let sweep = load(tmp.path(), "g.toml", &octo_sweep(3, 4));
    let one = run_sharded(&sweep, &tmp.path().join("g1"), 1, &gpu);
    let three = run_sharded(&sweep, &tmp.path().join("g3"), 3, &gpu);
    assert_eq!(three, one);
}

/// Point p's episode e is the env with global index p·E + e: the dummy env's return is
/// gain·a·length, with gain drawn from (seed, p·E + e) and length, a swept per point —
/// across chunks and shards.
#[test]
fn every_point_takes_its_own_row_and_its_own_envs_draws() {
    let tmp = tempfile::tempdir().unwrap();
    let text = r#"
episodes = 3
seed = 11
chunk_points = 4
metrics = ["return", "length", "terminated_fraction"]
[env]
name = "dummy"
[env.params.params]
gain = { kind = "uniform", lo = 1.0, hi = 2.0 }
[actor]
kind = "fixed"
action = [0.5]
[[grid]]
param = "length"
values = [2.0, 3.0, 5.0]
[[grid]]
param = "a"
values = [0.25, 0.5, 1.0]
"#;
    let sweep = load(tmp.path(), "d.toml", text);
    let csv = run_sharded(&sweep, &tmp.path().join("d"), 2, &Backend::Cpu);
    let gain = Dist::Uniform { lo: 1.0, hi: 2.0 }.to_gpu();
    for (p, line) in csv.lines().skip(1).enumerate() {
        let f: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let (length, a) = (f[1], f[2]);
        assert_eq!(f[0] as usize, p);
        // a = 1 terminates at the first step.
        let steps = if a == 1.0 { 1.0 } else { length };
        let want: f64 = (0..3)
            .map(|e| {
                let key = RngKey::new(11, (p * 3 + e) as u32, 0);
                Dist::sample(&gain, &key, streams::PARAMS) as f64 * a * steps
            })
            .sum::<f64>()
            / 3.0;
        assert!(
            (f[3] - want).abs() < 1e-5 * want,
            "point {p}: {line} vs {want}"
        );
        assert_eq!(f[4], steps, "point {p}");
        assert_eq!(f[5], if a == 1.0 { 1.0 } else { 0.0 }, "point {p}");
    }
    // Two axes: a heat map per metric; the actor's own action (a = 0.5) is marked.
    let r = sweep::report(&tmp.path().join("d")).unwrap();
    assert_eq!(r.figures.len(), 6, "{:?}", r.figures);
    assert!(r.notes.iter().any(|n| n.contains("marks")), "{:?}", r.notes);
    let svg = std::fs::read_to_string(tmp.path().join("d/figures/return.svg")).unwrap();
    assert!(
        svg.contains("length (steps)") && svg.contains("marked"),
        "labels"
    );
}

#[test]
fn a_killed_run_resumes_to_the_uninterrupted_result() {
    let tmp = tempfile::tempdir().unwrap();
    // 24 chunks of 2 points × 2 flights of 2 s on the CPU runner.
    let text = octo_sweep(5, 2)
        .replace("episode_seconds = 1.0", "episode_seconds = 2.0")
        .replace("values = [1.0, 4.0, 8.0]", "lo = 1.0\nhi = 10.0\nn = 10")
        .replace(
            "n = 5\n",
            "n = 5\n[[grid]]\nparam = \"r3\"\nvalues = [1.0]\n",
        );
    let file = write(tmp.path(), "k.toml", &text);
    let sweep = Sweep::load(&file).unwrap();
    assert_eq!(sweep.plan.chunks(), 25);
    let whole = run_sharded(&sweep, &tmp.path().join("whole"), 1, &Backend::Cpu);

    let dir = tmp.path().join("killed");
    let run = format!(
        "run {} --out {} --backend cpu --json",
        file.display(),
        dir.display()
    );
    let mut child = std::process::Command::new(crate::common::bin())
        .arg("sweep")
        .args(run.split_whitespace())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let chunks = dir.join("chunks");
    let start = Instant::now();
    let count = || std::fs::read_dir(&chunks).map_or(0, |d| d.count());
    while count() < 2 && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let done = count();
    eprintln!("killed after {done} of 25 chunks");
    assert!(done >= 2, "no chunk written within 60 s");
    // What a kill can leave besides finished chunks: a temp file of an unfinished write,
    // and (as if written by a broken disk) a garbled chunk file; both are redone.
    std::fs::write(chunks.join(".chunk-000024.json.tmp99999"), b"{\"half").unwrap();
    std::fs::write(chunks.join("chunk-000001.json"), b"garbage").unwrap();
    let o = sweep_cli(&run, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = json_line(&o);
    if done < 25 {
        assert!(summary["chunks_run"].as_u64().unwrap() >= 1, "{summary}");
        assert!(summary["chunks_cached"].as_u64().unwrap() < 25, "{summary}");
    }
    let resumed = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    assert_eq!(resumed, whole);
    // A finished run reruns as a no-op that rewrites the same file.
    let o = sweep_cli(&run, &[]);
    assert_eq!(json_line(&o)["chunks_cached"], 25);
    assert_eq!(
        std::fs::read_to_string(dir.join("results.csv")).unwrap(),
        whole
    );
}

/// Asserts that merging `dir` (of `shards`) fails with a message naming every needle.
fn refused(dir: &Path, shards: Option<usize>, needles: &[&str]) {
    let e = sweep::merge(dir, shards).unwrap_err().to_string();
    for n in needles {
        assert!(e.contains(n), "`{n}` not in: {e}");
    }
}

/// Runs `check` with line `line` of `path` replaced by `edit(line)`, then restores the file.
fn with_edited_line(path: &Path, line: usize, edit: impl Fn(&str) -> String, check: impl FnOnce()) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[line] = edit(&lines[line]);
    let edited = lines.join("\n") + "\n";
    assert_ne!(edited, text);
    std::fs::write(path, edited).unwrap();
    check();
    std::fs::write(path, text).unwrap();
}

#[test]
fn merge_refuses_missing_foreign_and_modified_shards_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = load(tmp.path(), "m.toml", &octo_sweep(1, 3));
    let dir = tmp.path().join("m");
    let good = run_sharded(&sweep, &dir, 3, &Backend::Cpu);
    let shard = |k: usize, ext: &str| dir.join(format!("shard-{k}-of-3.{ext}"));

    // Missing.
    let saved = std::fs::read(shard(1, "jsonl")).unwrap();
    std::fs::remove_file(shard(1, "jsonl")).unwrap();
    refused(
        &dir,
        None,
        &["missing 1 of 3", "shard-1-of-3.jsonl", "--shard k/3"],
    );
    std::fs::write(shard(1, "jsonl"), &saved).unwrap();

    // A value edited in the JSON lines (the first point's first metric), then in the CSV.
    let prefix = |l: &str| l.replacen("\"metrics\":[", "\"metrics\":[1", 1);
    with_edited_line(&shard(2, "jsonl"), 1, prefix, || {
        refused(&dir, None, &["shard-2-of-3.jsonl", "modified"])
    });
    let field3 = |l: &str| {
        let mut f: Vec<String> = l.split(',').map(String::from).collect();
        f[3] = format!("1{}", f[3]);
        f.join(",")
    };
    with_edited_line(&shard(0, "csv"), 1, field3, || {
        refused(&dir, None, &["shard-0-of-3.csv", "modified"])
    });

    // A shard of another sweep (another seed: another hash), CSV and all.
    let foreign = load(tmp.path(), "f.toml", &octo_sweep(2, 3));
    let fdir = tmp.path().join("f");
    run_sharded(&foreign, &fdir, 3, &Backend::Cpu);
    let copy = |from: &Path, to: &Path| {
        for ext in ["jsonl", "csv"] {
            let name = format!("shard-1-of-3.{ext}");
            std::fs::copy(from.join(&name), to.join(&name)).unwrap();
        }
    };
    copy(&fdir, &dir);
    refused(
        &dir,
        None,
        &["shard-1-of-3.jsonl", "another sweep", &foreign.hash],
    );
    let again = tmp.path().join("again");
    let ours = run_sharded(&sweep, &again, 3, &Backend::Cpu);
    assert_eq!(ours, good);
    copy(&again, &dir);

    // Shards of another K beside: named, and each K merged on request.
    sweep::run(
        &sweep,
        &dir,
        Shard::new(0, 2).unwrap(),
        &Backend::Cpu,
        &mut |_, _| {},
    )
    .unwrap();
    refused(&dir, None, &["K = 2", "K = 3", "--shards K"]);
    refused(&dir, Some(2), &["missing 1 of 2", "shard-1-of-2.jsonl"]);
    sweep::merge(&dir, Some(3)).unwrap();
    assert_eq!(
        std::fs::read_to_string(dir.join("results.csv")).unwrap(),
        good
    );

    // A directory holds one sweep: another file's run there is refused.
    let e = sweep::run(&foreign, &dir, Shard::ALL, &Backend::Cpu, &mut |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("another sweep file") && e.contains("f.toml"),
        "{e}"
    );
}

/// The error of a sweep file (as `paramix sweep run` would report it).
fn bad_file(text: &str) -> String {
    Sweep::parse(Path::new("bad.toml"), text)
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_sweep_files_are_refused_naming_the_field() {
    let ok = octo_sweep(0, 2);
    Sweep::parse(Path::new("ok.toml"), &ok).unwrap();
    let cases: [(String, &[&str]); 10] = [
        (
            ok.replace("param = \"r5\"", "param = \"r9\""),
            &["grid[0].param", "unknown parameter `r9`", "r1", "kpx"],
        ),
        (
            ok.replace("[1.0, 4.0, 8.0]", "[]"),
            &["grid[0] (r5).values", "empty axis"],
        ),
        (
            ok.replace("lo = 1.0\nhi = 10.0", "lo = 10.0\nhi = 1.0"),
            &["grid[1] (r6).lo/hi", "inverted range", "lo = 10 > hi = 1"],
        ),
        (
            ok.replace("episodes = 2", "episodes = 0"),
            &["episodes", "≥ 1"],
        ),
        (
            ok.replace("episodes = 2", "epsiodes = 2"),
            &["bad.toml", "epsiodes"],
        ),
        (
            ok.replace("n = 5", "n = 0"),
            &["grid[1] (r6).n", "empty axis"],
        ),
        (
            ok.replace("[1.0, 4.0, 8.0]", "[1.0, 400.0]"),
            &["grid[0] (r5).values", "r5 = 400", "valid range"],
        ),
        (
            ok.replace("\"return\",", "\"scratches\","),
            &["metrics", "scratches", "assist"],
        ),
        (
            ok.replace("kind = \"fixed\"", "kind = \"scripted\""),
            &["actor.kind", "assist"],
        ),
        (
            ok.replace("chunk_points = 2", "chunk_points = 0"),
            &["chunk_points"],
        ),
    ];
    for (text, needles) in &cases {
        let e = bad_file(text);
        for n in *needles {
            assert!(e.contains(n), "`{n}` not in: {e}");
        }
    }
    let e = "3/3".parse::<Shard>().unwrap_err().to_string();
    assert!(
        e.contains("shard") && e.contains("k = 3") && e.contains("K = 3"),
        "{e}"
    );
    #[cfg(feature = "learn")]
    {
        let e = bad_file(&ok.replace("kind = \"fixed\"", "kind = \"policy\"\ndir = \"nowhere\""));
        assert!(e.contains("actor.dir") && e.contains("nowhere"), "{e}");
    }
    // Through the CLI: exit code 2, no panic, the field named.
    let tmp = tempfile::tempdir().unwrap();
    let f = write(tmp.path(), "s.toml", &ok);
    let out = tmp.path().join("o");
    let (f, out) = (f.display(), out.display());
    let o = sweep_cli(&format!("run {f} --out {out} --shard 3/3"), &[]);
    assert_refused(&o, "shard 3/3", &["shard", "k = 3"]);
    let g = write(tmp.path(), "g.toml", &cases[2].0);
    let o = sweep_cli(&format!("run {} --out {out}", g.display()), &[]);
    assert_refused(&o, "inverted range", &["grid[1] (r6).lo/hi", "g.toml"]);
}

#[test]
fn the_shipped_example_sweeps_parse_to_their_points() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/sweeps");
    for (file, points, columns) in [
        ("motor56_plane.toml", 1369, vec!["r5", "r6"]),
        ("gains_motor3.toml", 5 * 19 * 19, vec!["r3", "kpx", "kdx"]),
        (
            "assist_strength_tremor.toml",
            150,
            vec!["strength", "tremor"],
        ),
    ] {
        let s = Sweep::load(&root.join(file)).unwrap();
        assert_eq!(s.plan.points, points, "{file}");
        assert_eq!(s.columns(), columns, "{file}");
    }
    let s = Sweep::load(&root.join("motor56_plane.toml")).unwrap();
    assert_eq!(s.point(0), vec![1.0, 1.0]);
    assert_eq!(s.point(38), vec![1.25, 1.25]);
    assert_eq!(s.point(37), vec![1.25, 1.0]);
    assert_eq!(s.point(1368), vec![10.0, 10.0]);
}

/// The scripted assist controller over strength × a tied tremor axis: tremor costs
/// scratches (docs/envs/assist.md §11: 91.9 without, 30.5 under the tremor preset).
#[test]
fn the_scripted_assist_controller_sweeps_strength_and_tremor() {
    let tmp = tempfile::tempdir().unwrap();
    let text = r#"
episodes = 8
metrics = ["scratches", "success_fraction"]
[env]
name = "assist"
[actor]
kind = "scripted"
[[grid]]
name = "tremor"
params = ["tremor1", "tremor2", "tremor3"]
values = [0.0, 0.3]
"#;
    let sweep = load(tmp.path(), "a.toml", text);
    let csv = run_sharded(&sweep, &tmp.path().join("a"), 1, &Backend::Cpu);
    let s: Vec<f64> = column(&csv, "scratches")
        .iter()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(s[0] > 80.0 && s[1] < s[0] - 20.0, "{csv}");
    // One axis: the report draws each metric against it.
    let r = sweep::report(&tmp.path().join("a")).unwrap();
    assert_eq!(r.figures.len(), 4, "{:?}", r.figures);
    let svg = std::fs::read_to_string(tmp.path().join("a/figures/scratches.svg")).unwrap();
    assert!(svg.contains("tremor (rad)") && svg.contains("scratches per episode"));
}

#[test]
fn the_cli_runs_reports_and_writes_slurm_scripts() {
    // `sweep run` without --backend runs on the wgpu adapter.
    let _ = crate::gpu_or_skip!();
    let tmp = tempfile::tempdir().unwrap();
    let f = write(tmp.path(), "c.toml", &octo_sweep(0, 8));
    let dir = tmp.path().join("c");
    let (f, d) = (f.display(), dir.display());
    let o = sweep_cli(&format!("run {f} --out {d} --json"), &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = json_line(&o);
    assert_eq!(
        (s["shards"].as_u64(), s["chunks_run"].as_u64()),
        (Some(1), Some(2))
    );
    assert!(s["env_steps_per_s"].as_f64().unwrap() > 0.0, "{s}");
    let o = sweep_cli(&format!("report {d} --json"), &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = json_line(&o);
    assert_eq!(r["points"], 15);
    for ext in ["png", "svg"] {
        assert!(dir.join(format!("figures/tracking_error.{ext}")).exists());
    }
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        md.contains("| tracking_error |") && md.contains("figures/tracking_error.png"),
        "{md}"
    );

    // Shard index from the task's environment: Slurm, then Kubernetes.
    for (var, k) in [("SLURM_ARRAY_TASK_ID", "2"), ("JOB_COMPLETION_INDEX", "1")] {
        let run = format!("run {f} --out {d} --shards 4 --backend cpu --json");
        let o = sweep_cli(&run, &[(var, k)]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(json_line(&o)["shard"].as_u64(), Some(k.parse().unwrap()));
        assert!(dir.join(format!("shard-{k}-of-4.jsonl")).exists());
    }
    let o = sweep_cli(&format!("run {f} --out {d} --shards 4"), &[]);
    assert_refused(
        &o,
        "no task index",
        &["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"],
    );

    let slurm = format!("slurm {f} --out {d} --shards 4");
    let o = sweep_cli(
        &format!("{slurm} --partition gpu --time 00:30:00 --json"),
        &[],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let job = json_line(&o);
    let array = std::fs::read_to_string(job["array_script"].as_str().unwrap()).unwrap();
    for want in [
        "#SBATCH --array=0-3",
        "#SBATCH --partition=gpu",
        "#SBATCH --time=00:30:00",
        "--shards 4",
        "sweep run",
    ] {
        assert!(array.contains(want), "`{want}` not in {array}");
    }
    let merge = std::fs::read_to_string(job["merge_script"].as_str().unwrap()).unwrap();
    assert!(
        merge.contains("sweep merge") && merge.contains("--shards 4"),
        "{merge}"
    );
    let o = sweep_cli(&format!("{slurm} --time 1:30"), &[]);
    assert_refused(&o, "bad time", &["--time", "HH:MM:SS"]);
    let (f, d) = (f.to_string(), d.to_string());
    let o = paramix(&[
        "sweep",
        "slurm",
        &f,
        "--out",
        &d,
        "--shards",
        "2",
        "--partition",
        "a b",
    ]);
    assert_refused(&o, "bad partition", &["--partition"]);
}

/// A real job array on the localhost cluster of `scripts/slurm-localhost.sh` (CI starts it
/// and sets `PARAMIX_SLURM=1`): four tasks through `paramix sweep slurm --submit`, the merge
/// job after them, and the merged file equal to the single-process run's.
#[test]
fn a_slurm_job_array_merges_to_the_single_process_result() {
    if std::env::var_os("PARAMIX_SLURM").is_none() {
        eprintln!(
            "SKIP a_slurm_job_array_merges_to_the_single_process_result: PARAMIX_SLURM is not \
             set (start a cluster with `eval \"$(scripts/slurm-localhost.sh start)\"`)"
        );
        return;
    }
    let backend = if crate::gpu_part!().is_some() {
        "wgpu"
    } else {
        "cpu"
    };
    let tmp = tempfile::tempdir().unwrap();
    let f = write(tmp.path(), "slurm.toml", &octo_sweep(9, 2));
    let single = tmp.path().join("single");
    let f = f.display();
    let o = sweep_cli(
        &format!("run {f} --out {} --backend {backend}", single.display()),
        &[],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let dir = tmp.path().join("cluster");
    let t0 = Instant::now();
    let d = dir.display();
    let submit = format!("slurm {f} --out {d} --shards 4 --submit --backend {backend} --json");
    let o = sweep_cli(&submit, &[]);
    assert!(o.status.success(), "submission failed: {}", stderr(&o));
    let job = json_line(&o);
    let merge_id = job["merge_job"]
        .as_str()
        .expect("a merge job id")
        .to_string();
    let gone = || {
        let q = std::process::Command::new("squeue")
            .args(["-h", "-j", &merge_id])
            .output()
            .unwrap();
        String::from_utf8_lossy(&q.stdout).trim().is_empty()
    };
    while !gone() {
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the jobs did not finish in 300 s"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    eprintln!(
        "slurm: 4-task array and merge job done in {:.1} s after submission",
        t0.elapsed().as_secs_f64()
    );
    let state = std::process::Command::new("scontrol")
        .args(["show", "job", &merge_id])
        .output()
        .unwrap();
    let state = String::from_utf8_lossy(&state.stdout);
    let log =
        |name: &str| std::fs::read_to_string(dir.join("slurm").join(name)).unwrap_or_default();
    assert!(
        state.contains("JobState=COMPLETED"),
        "merge job: {state}\nmerge.out: {}\nshard 0: {}",
        log("merge.out"),
        log("shard-0-of-4.out")
    );
    for k in 0..4 {
        assert!(dir.join(format!("shard-{k}-of-4.jsonl")).exists());
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("results.csv")).unwrap(),
        std::fs::read_to_string(single.join("results.csv")).unwrap()
    );
    assert!(dir.join("figures/tracking_error.png").exists());
}

/// A trained policy as the actor (`--features learn`): its training env when the file gives
/// none, the same numbers as `paramix eval` at the training parameters (point 0), and the
/// same merged file for any K.
#[cfg(feature = "learn")]
#[test]
fn a_trained_policy_sweeps_like_its_own_evaluation() {
    use paramix::ppo::{run, Checkpoint, PpoConfig};
    let tmp = tempfile::tempdir().unwrap();
    let cfg = PpoConfig {
        num_envs: 16,
        steps_per_env: 8,
        total_steps: 16 * 8 * 2,
        ..PpoConfig::preset(paramix::EnvName::Pendulum)
    };
    run::train(cfg, &tmp.path().join("policy"), false, None, &mut |_, _| {}).unwrap();
    let text = r#"
episodes = 4
seed = 7
chunk_points = 1
metrics = ["return", "length"]
[actor]
kind = "policy"
dir = "policy"
[[grid]]
param = "g"
values = [10.0, 12.0, 14.0]
"#;
    let sweep = load(tmp.path(), "p.toml", text);
    let one = run_sharded(&sweep, &tmp.path().join("p1"), 1, &Backend::Cpu);
    assert_eq!(
        run_sharded(&sweep, &tmp.path().join("p2"), 2, &Backend::Cpu),
        one
    );
    let ck = Checkpoint::load(&tmp.path().join("policy")).unwrap();
    let (_, eval) = paramix::ppo::evaluate(&ck, 4, 7, None).unwrap();
    let ret = column(&one, "return");
    assert_eq!(ret[0], eval.mean_return.to_string(), "{one}");
    assert_ne!(ret[0], ret[2]);
}
