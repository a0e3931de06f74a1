"""The examples and the benchmark, end to end with their quick settings."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
PYTHON_DIR = HERE.parent


def run(script: Path, *args: str, cwd: Path) -> dict:
    env = dict(os.environ)
    out = subprocess.run(
        [sys.executable, str(script), *args], check=True, capture_output=True, text=True,
        timeout=600, cwd=cwd, env=env,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_ppo_quick_runs_end_to_end(tmp_path):
    r = run(PYTHON_DIR / "examples" / "ppo_pendulum.py", "--quick", "--json", cwd=tmp_path)
    assert r["env"] == "pendulum" and r["updates"] == 4 and r["envs"] == 64
    assert r["env_steps"] == 4 * 64 * 16
    assert r["eval_episodes"] == 8
    # a pendulum return over 200 steps lies in [-200·(π² + 6.4 + 0.004), 0]
    assert -3300 < r["eval_mean_return"] < 0


def test_ppo_learns_a_little_in_a_few_updates(tmp_path):
    """Not the full run (docs/python.md has it), but learning must show: after 12 updates
    of the preset the deterministic return beats the untrained policy's."""
    untrained = run(PYTHON_DIR / "examples" / "ppo_pendulum.py", "--updates", "1", "--lr", "0",
                    "--eval-episodes", "32", "--json", cwd=tmp_path)
    trained = run(PYTHON_DIR / "examples" / "ppo_pendulum.py", "--updates", "16",
                  "--eval-episodes", "32", "--json", cwd=tmp_path)
    assert trained["eval_mean_return"] > untrained["eval_mean_return"] + 100, (trained, untrained)


def test_grid_heatmap_quick_draws_the_png(tmp_path):
    pytest.importorskip("matplotlib", reason="the heat map example draws with matplotlib")
    png = tmp_path / "grid.png"
    r = run(PYTHON_DIR / "examples" / "grid_heatmap.py", "--quick", "--json", "--out", str(png), cwd=tmp_path)
    assert r["points"] == 36
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    # the un-faulted corner flies as the nominal octorotor does; r5 = r6 = 10 R0 crashes
    assert 0.5 < r["nominal_error_m"] < 0.8
    assert r["worst_r5"] == 10.0 and r["terminated"] > 0


def test_bench_quick_reports_every_row(tmp_path, paramix_bin):
    env = dict(os.environ, PARAMIX_BIN=str(paramix_bin))
    out = subprocess.run(
        [sys.executable, str(PYTHON_DIR / "bench.py"), "--quick", "--json", "--backends", "cpu"],
        check=True, capture_output=True, text=True, timeout=600, cwd=tmp_path, env=env,
    ).stdout
    r = json.loads(out.strip().splitlines()[-1])
    assert r["machine"]["cpu"] and r["machine"]["cores"] >= 1
    modes = {(row["mode"], row["envs"]) for row in r["overhead"]}
    assert modes == {("step_k", 1024), ("step", 1024)}
    for row in r["overhead"]:
        assert row["python_env_steps_per_s"] > 0 and row["binary_env_steps_per_s"] > 0
        # quick rows are a few dispatches on a possibly busy machine: only sane, not tight
        assert 0.05 < row["ratio"] < 20
    sizes = {row["envs"] for row in r["gymnasium"]}
    assert sizes == {2, 64}
    assert all(row["paramix_cpu_env_steps_per_s"] > 0 for row in r["gymnasium"])


def test_the_readme_example_runs_and_its_grid_reads_as_the_nominal_flights():
    """The README's Python block, as written: a 64 × 64 grid of motor-5 × motor-6 faults,
    one 20 s flight each under the nominal gains."""
    readme = (PYTHON_DIR.parent / "README.md").read_text()
    block = readme.split("```python\n", 1)[1].split("```", 1)[0]
    printed = []
    scope = {"print": lambda *a, **k: printed.append(a)}
    exec(compile(block, "README.md", "exec"), scope)
    (grid,) = printed[0]
    assert grid.shape == (64, 64)
    # the healthy corner is the nominal flight (0.658 m, docs/envs/octorotor.md), and a
    # fault makes it worse along both axes
    assert abs(grid[0, 0] - 0.658) < 0.002, grid[0, 0]
    assert grid[-1, 0] > grid[0, 0] and grid[0, -1] > grid[0, 0]
