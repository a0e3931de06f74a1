"""A domain-randomisation grid over two octorotor parameters through `set_params`: the
nominal gains fly every point of motor 5 × motor 6 winding resistance (multiples of R0),
one 20 s flight per env, and the mean tracking error is drawn as a heat map.

    python python/examples/grid_heatmap.py --out runs/python/grid_r5_r6.png
    python python/examples/grid_heatmap.py --quick --out runs/python/grid_quick.png   # 6 × 6 (CI)
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import paramix

NOMINAL_GAINS = [0.5, 0.1, 0.5, 0.1]


def fly_grid(points: int, lo: float, hi: float, backend: str, seed: int = 0):
    values = np.linspace(lo, hi, points)
    envs = paramix.VecEnv("octorotor", points * points, backend=backend)
    # the grid's last axis (r6) varies fastest: env g flies point (g // points, g % points)
    envs.set_params({"grid": {"r5": values, "r6": values}})
    envs.reset(seed=seed)
    xi = envs.xi
    i5, i6 = envs.param_names.index("r5"), envs.param_names.index("r6")
    r5, r6 = xi[:, i5].reshape(points, points), xi[:, i6].reshape(points, points)
    assert np.allclose(r5[:, 0], values) and np.allclose(r6[0, :], values), "grid order"
    actions = np.tile(np.asarray(NOMINAL_GAINS, np.float32), (envs.num_envs, 1))
    t0 = time.perf_counter()
    _, _, terminated, truncated, info = envs.step(actions)  # one agent step: the whole flight
    seconds = time.perf_counter() - t0
    assert (terminated | truncated).all()
    error = info["final_info"]["metric_mean"].reshape(points, points)
    return values, error, terminated.reshape(points, points), envs, seconds


def draw(values, error, terminated, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.2), dpi=120)
    half = (values[1] - values[0]) / 2 if len(values) > 1 else 0.5
    extent = [values[0] - half, values[-1] + half, values[0] - half, values[-1] + half]
    # x: r5, y: r6 (the grid's rows are r5, so the image is its transpose)
    im = ax.imshow(error.T, origin="lower", extent=extent, cmap="viridis", aspect="equal")
    if terminated.any():
        i5, i6 = np.nonzero(terminated)
        ax.scatter(values[i5], values[i6], marker="x", color="red", s=12, label="terminated (> 10 m off)")
        ax.legend(loc="lower left", fontsize=8)
    ax.set_xlabel("motor 5 winding resistance r5 (× R0)")
    ax.set_ylabel("motor 6 winding resistance r6 (× R0)")
    ax.set_title("nominal gains: mean tracking error over a 20 s flight")
    fig.colorbar(im, ax=ax, label="mean tracking error (m)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--points", type=int, default=37, help="grid points per axis")
    p.add_argument("--lo", type=float, default=1.0, help="lowest resistance multiple")
    p.add_argument("--hi", type=float, default=10.0, help="highest resistance multiple")
    p.add_argument("--backend", default="auto")
    p.add_argument("--out", default="grid_r5_r6.png", help="the PNG to write")
    p.add_argument("--quick", action="store_true", help="a 6 × 6 grid")
    p.add_argument("--json", action="store_true", help="print one JSON line with the result")
    args = p.parse_args(argv)
    if args.quick:
        args.points = 6
    values, error, terminated, envs, seconds = fly_grid(args.points, args.lo, args.hi, args.backend)
    draw(values, error, terminated, args.out)
    worst = np.unravel_index(np.argmax(error), error.shape)
    result = {
        "points": int(error.size),
        "backend": envs.backend,
        "adapter": envs.adapter,
        "flight_seconds": round(seconds, 3),
        "nominal_error_m": float(error[0, 0]),
        "worst_error_m": float(error[worst]),
        "worst_r5": float(values[worst[0]]),
        "worst_r6": float(values[worst[1]]),
        "terminated": int(terminated.sum()),
        "png": args.out,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{error.size} flights in {seconds:.2f} s on {envs.adapter}; error {error.min():.3f}–"
              f"{error.max():.3f} m (worst at r5 = {result['worst_r5']:.2f}, r6 = {result['worst_r6']:.2f}); "
              f"figure: {args.out}")
    return result


if __name__ == "__main__":
    main()
