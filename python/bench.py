"""Env-steps/s from Python: paramix.VecEnv against the `paramix bench` binary on the same
machine in the same run (the Python layer's overhead), and against gymnasium's own
Pendulum-v1 under SyncVectorEnv and AsyncVectorEnv at equal N.

    python python/bench.py                 # a table
    python python/bench.py --json          # one JSON object
    python python/bench.py --quick --json  # small sizes (CI)

The overhead rows fly the octorotor as `paramix bench` does (one control step per env step,
the default action held): `step_k` holds it for K steps per call (one dispatch, the
binary's loop), `step` is one call per env step (obs, final obs and episode data read back
and handed to NumPy, against the binary at K = 1, which reads back only its bookkeeping).
The gymnasium rows step the pendulum with random torques.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

# This file sits beside the package's sources (python/paramix/), which would shadow the
# installed package (the sources lack the built extension): import the installed one.
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]
import paramix  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
KI = 1024


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def timed(fn, min_seconds: float, max_calls: int) -> tuple[int, float]:
    """Calls fn until min_seconds have passed (or max_calls): (calls, seconds)."""
    calls, t0 = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds or calls >= max_calls:
            return calls, dt


def octo(n: int, backend: str) -> paramix.VecEnv:
    return paramix.VecEnv("octorotor", n, backend=backend, config={"decision": {"every": 1}})


def python_octorotor(n: int, backend: str, steps: int, k: int, mode: str) -> float:
    envs = octo(n, backend)
    envs.reset(seed=1)
    a = np.tile(envs.action_default, (n, 1))
    if mode == "step_k":
        envs.step_k(a, k)  # warm-up (the binary warms up too)
        dispatches = max(1, steps // k)
        t0 = time.perf_counter()
        for _ in range(dispatches):
            envs.step_k(a, k)
        dt = time.perf_counter() - t0
        result = n * dispatches * k / dt
    else:
        envs.step(a)
        t0 = time.perf_counter()
        for _ in range(steps):
            envs.step(a)
        result = n * steps / (time.perf_counter() - t0)
    envs.close()
    return result


def binary_octorotor(binary: Path, n: int, backend: str, steps: int, k: int) -> dict:
    out = subprocess.run(
        [str(binary), "bench", "--env", "octorotor", "--envs", str(n), "--steps", str(steps),
         "--steps-per-dispatch", str(k), "--backend", backend, "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads([l for l in out.splitlines() if l.startswith("{")][0])


def pendulum_rate(envs, n: int, min_seconds: float) -> float:
    """Env-steps/s of a pendulum vector env of n envs under 8 rotating random torques, after
    a reset and one warm-up step; closes it."""
    envs.reset(seed=0)
    acts = [np.random.default_rng(i).uniform(-2, 2, (n, 1)).astype(np.float32) for i in range(8)]
    envs.step(acts[0])
    i = [0]

    def one():
        envs.step(acts[i[0] % 8])
        i[0] += 1

    calls, dt = timed(one, min_seconds, 100_000)
    envs.close()
    return n * calls / dt


def paramix_pendulum(n: int, backend: str, min_seconds: float) -> float:
    return pendulum_rate(paramix.VecEnv("pendulum", n, backend=backend), n, min_seconds)


def gym_pendulum(n: int, kind: str, min_seconds: float) -> tuple[float, float]:
    """(env-steps/s, seconds to build the vector env)."""
    import gymnasium as gym

    t0 = time.perf_counter()
    fns = [lambda: gym.make("Pendulum-v1")] * n
    envs = gym.vector.SyncVectorEnv(fns) if kind == "sync" else gym.vector.AsyncVectorEnv(fns, shared_memory=True)
    build = time.perf_counter() - t0
    return pendulum_rate(envs, n, min_seconds), build


def adapter_name() -> str | None:
    try:
        return paramix.VecEnv("dummy", 1, backend="wgpu").adapter
    except RuntimeError:
        return None


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="small sizes and short runs (CI)")
    p.add_argument("--backends", default="wgpu,cpu", help="backends of the overhead rows")
    p.add_argument("--repeats", type=int, default=3, help="overhead rows: best of this many runs of each side")
    p.add_argument("--binary", default=os.environ.get("PARAMIX_BIN", str(REPO / "target" / "release" / "paramix")))
    args = p.parse_args(argv)
    log = (lambda *a: print(*a, file=sys.stderr, flush=True)) if args.json else print
    binary = Path(args.binary)
    adapter = adapter_name()
    backends = [b for b in args.backends.split(",") if b and (b != "wgpu" or adapter)]
    if args.quick:
        args.repeats = 1
        sizes, steps, k, gym_sizes, async_sizes, min_s = [KI], 200, 100, [64], [2], 0.2
    else:
        sizes, steps, k, gym_sizes, async_sizes, min_s = [KI, 16 * KI, 256 * KI], 1000, 100, [KI, 16 * KI], [2, 8, 32], 1.0
    result = {
        "machine": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "adapter": adapter,
            "python": platform.python_version(),
            "paramix": paramix.__version__,
            # other work on the machine skews every number: the 1-minute load at the start
            "load_average_start": os.getloadavg()[0],
        },
        "repeats": args.repeats,
        "overhead": [],
        "gymnasium": [],
    }
    for backend in backends:
        for n in sizes:
            # fewer env steps at 256 Ki, so that each row takes seconds, not minutes
            s = steps if n < 256 * KI else max(k, steps // 5)
            for mode, kk in (("step_k", k), ("step", 1)):
                # one call per env step: about 3 M env steps per row
                s_mode = s if mode == "step_k" else max(10, min(200, (3 << 20) // n))
                row = {"env": "octorotor", "backend": backend, "envs": n, "mode": mode, "k": kk, "steps": s_mode}
                # best of `repeats`, Python and binary alternating, against a busy machine's noise
                py, binr = [], []
                for _ in range(args.repeats):
                    py.append(python_octorotor(n, backend, s_mode, kk, mode))
                    if binary.is_file():
                        binr.append(binary_octorotor(binary, n, backend, s_mode, kk)["env_steps_per_s"])
                row["python_env_steps_per_s"] = max(py)
                if binr:
                    row["binary_env_steps_per_s"] = max(binr)
                    row["ratio"] = row["python_env_steps_per_s"] / row["binary_env_steps_per_s"]
                    row["overhead_pct"] = 100 * (1 - row["ratio"])
                result["overhead"].append(row)
                log(f"octorotor {backend:5} N={n:<7} {mode:6} K={kk:<3} python {row['python_env_steps_per_s'] / 1e6:8.2f} M/s"
                    + (f"  binary {row['binary_env_steps_per_s'] / 1e6:8.2f} M/s  ratio {row['ratio']:.3f}" if "ratio" in row else ""))
    # gymnasium's Pendulum-v1 against the paramix pendulum, at equal N
    for n in sorted(set(gym_sizes + async_sizes)):
        row = {"env": "pendulum", "envs": n}
        for backend in backends:
            row[f"paramix_{backend}_env_steps_per_s"] = paramix_pendulum(n, backend, min_s)
        if n in gym_sizes:
            row["sync_env_steps_per_s"], row["sync_build_s"] = gym_pendulum(n, "sync", min_s)
        if n in async_sizes:
            row["async_env_steps_per_s"], row["async_build_s"] = gym_pendulum(n, "async", min_s)
        result["gymnasium"].append(row)
        log("pendulum N=%-6d " % n + "  ".join(f"{key[:-len('_env_steps_per_s')]} {v / 1e6:.3f} M/s"
                                                for key, v in row.items() if key.endswith("_env_steps_per_s")))
    result["notes"] = (
        "AsyncVectorEnv runs one process per env: measured at %s envs only (each process "
        "imports numpy and gymnasium, ~tens of MiB, and %d cores serve them all); "
        "SyncVectorEnv steps its envs one by one in Python: measured at %s envs."
        % (async_sizes, os.cpu_count() or 0, gym_sizes)
    )
    result["machine"]["load_average_end"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
