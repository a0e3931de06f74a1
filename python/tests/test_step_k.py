"""`step_k`: K steps with held actions in one dispatch equal K calls of `step`."""

import numpy as np
import pytest

import paramix
from conftest import held, run_json


def test_step_k_equals_k_steps(backend):
    n, k = 24, 450
    kw = dict(backend=backend, desync=True)
    fast = paramix.VecEnv("pendulum", n, **kw)
    slow = paramix.VecEnv("pendulum", n, **kw)
    fast.reset(seed=2)
    slow.reset(seed=2)
    a = np.linspace(-2, 2, n, dtype=np.float32).reshape(n, 1)
    out = fast.step_k(a, k)
    assert isinstance(out, paramix.Rollout)
    total = np.zeros(n, np.float64)
    episodes = np.zeros(n, int)
    last = {key: np.zeros(n) for key in ("r", "l", "inner_steps", "metric_sum", "aux")}
    for _ in range(k):
        _, r, te, tr, info = slow.step(a)
        total += r
        done = te | tr
        episodes += done
        if done.any():
            for key in ("r", "l"):
                last[key][done] = info["episode"][key][done]
            for key in ("inner_steps", "metric_sum", "aux"):
                last[key][done] = info["final_info"][key][done]
    assert out.reward_sum.dtype == np.float32 and out.reward_sum.shape == (n,)
    assert out.episodes.dtype == np.uint32
    np.testing.assert_array_equal(out.episodes, episodes)
    assert (episodes >= 2).all()
    tol = dict(rtol=1e-5) if backend == "cpu" else dict(rtol=1e-3, atol=1e-2)
    np.testing.assert_allclose(out.reward_sum, total, **tol)
    ep = out.last_episode
    np.testing.assert_array_equal(ep["mask"], episodes > 0)
    np.testing.assert_array_equal(ep["l"], last["l"])
    np.testing.assert_array_equal(ep["inner_steps"], last["inner_steps"])
    for key in ("r", "metric_sum", "aux"):
        np.testing.assert_allclose(ep[key], last[key], **tol)
    # and both batches go on from the same state
    _, r_fast, *_ = fast.step(a)
    _, r_slow, *_ = slow.step(a)
    np.testing.assert_allclose(r_fast, r_slow, **tol)


def test_step_k_flies_as_paramix_fly(backend, paramix_bin):
    """One control step per agent step, 2000 of them in one dispatch: the CLI's flight."""
    (cli,) = run_json(paramix_bin, "fly", "--fault", "3:7.17", "--json", "--backend", backend)
    envs = paramix.VecEnv("octorotor", 1, backend=backend, config={"decision": {"every": 1}})
    envs.reset(seed=0)
    xi = envs.xi
    xi[0, envs.param_names.index("r3")] = 7.17  # × R0
    envs.set_xi([0], xi)
    out = envs.step_k(held(envs, [0.5, 0.1, 0.5, 0.1]), 2000)
    assert out.episodes[0] == 1
    ep = out.last_episode
    assert ep["inner_steps"][0] == 2000 and ep["l"][0] == 2000
    assert ep["metric_mean"][0] == pytest.approx(cli["mean_tracking_error"], rel=1e-5)
    assert ep["r"][0] == pytest.approx(cli["return"], rel=1e-5)
    assert out.reward_sum[0] == pytest.approx(cli["return"], rel=1e-5)
    assert not ep["terminated"][0]


def test_step_k_counts_nothing_for_envs_still_running():
    envs = paramix.VecEnv("pendulum", 3, backend="cpu")
    envs.reset()
    out = envs.step_k(held(envs, [0.0]), 10)
    assert (out.episodes == 0).all() and not out.last_episode["mask"].any()
    assert (out.last_episode["r"] == 0).all()
    assert (out.reward_sum < 0).all()
