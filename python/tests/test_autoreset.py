"""Same-step autoreset: `final_obs` is the env's last observation (against the pendulum's
equations, the engine's own recorded sensor signals and the dummy env's closed form), the
returned obs is the next episode's first, and the episode summaries match gymnasium's
`RecordEpisodeStatistics`."""

import gymnasium as gym
import numpy as np
import pytest

import paramix
from conftest import held


def pendulum_step(obs, u, g=10.0, m=1.0, l=1.0, dt=0.05):
    """Gymnasium's Pendulum-v1 in float64 from an observation: (next obs, reward)."""
    th = np.arctan2(obs[:, 1].astype(np.float64), obs[:, 0].astype(np.float64))
    thdot = obs[:, 2].astype(np.float64)
    u = np.clip(u[:, 0].astype(np.float64), -2, 2)
    norm = ((th + np.pi) % (2 * np.pi)) - np.pi
    reward = -(norm**2 + 0.1 * thdot**2 + 0.001 * u**2)
    thdot2 = np.clip(thdot + (3 * g / (2 * l) * np.sin(th) + 3.0 / (m * l**2) * u) * dt, -8, 8)
    th2 = th + thdot2 * dt
    return np.stack([np.cos(th2), np.sin(th2), thdot2], axis=1), reward


def test_pendulum_truncates_at_200_with_its_last_obs(backend):
    n = 5
    envs = paramix.VecEnv("pendulum", n, backend=backend, measure_steps=1)
    obs, _ = envs.reset(seed=9)
    rng = np.random.default_rng(3)
    returns = np.zeros(n)
    for t in range(1, 201):
        a = rng.uniform(-2, 2, size=(n, 1)).astype(np.float32)
        expect, expect_r = pendulum_step(obs, a)
        obs, r, te, tr, info = envs.step(a)
        returns += r
        np.testing.assert_allclose(r, expect_r, rtol=1e-4, atol=1e-4)
        assert not te.any()
        if t < 200:
            assert not tr.any() and "final_obs" not in info
            np.testing.assert_allclose(obs, expect, atol=2e-5)
    assert tr.all()
    final = info["final_obs"]
    assert info["_final_obs"].all()
    # the last observation: the equations from the obs before, and the engine's own sensors
    np.testing.assert_allclose(final, expect, atol=2e-5)
    meas = envs.measurements()
    assert meas.shape == (1, n, 2)
    th, thdot = meas[0, :, 0], meas[0, :, 1]
    np.testing.assert_allclose(final[:, 0], np.cos(th), atol=1e-5)
    np.testing.assert_allclose(final[:, 1], np.sin(th), atol=1e-5)
    np.testing.assert_allclose(final[:, 2], thdot, atol=1e-6)
    # the returned obs starts the next episode: θ̇ ~ U(-1, 1), and not the final obs
    assert (np.abs(obs[:, 2]) <= 1).all()
    assert not np.allclose(obs, final)
    ep = info["episode"]
    np.testing.assert_array_equal(ep["l"], np.full(n, 200))
    np.testing.assert_allclose(ep["r"], returns, rtol=1e-5)
    fi = info["final_info"]
    np.testing.assert_array_equal(fi["inner_steps"], np.full(n, 200))
    np.testing.assert_allclose(fi["metric_sum"], -returns, rtol=1e-4)  # the cost
    np.testing.assert_allclose(fi["aux"], np.abs(np.arctan2(final[:, 1], final[:, 0])), atol=1e-5)
    assert fi["_aux"].all() and info["_final_info"].all()


def test_dummy_terminates_on_plus_one_in_the_same_step(backend):
    envs = paramix.VecEnv("dummy", 4, backend=backend, params={"params": {"gain": {"kind": "fixed", "value": 2.5}}})
    obs, _ = envs.reset(seed=0)
    np.testing.assert_array_equal(obs[:, 0], 2.5)
    np.testing.assert_array_equal(obs[:, 1], 0)
    a = np.array([[0.5], [0.0], [1.0], [-1.0]], np.float32)
    obs, r, te, tr, info = envs.step(a)
    np.testing.assert_allclose(r, 2.5 * a[:, 0])
    np.testing.assert_array_equal(te, [False, False, True, False])
    assert not tr.any()
    np.testing.assert_array_equal(info["_final_obs"], te)
    np.testing.assert_array_equal(info["_episode"], te)
    final = info["final_obs"][2]
    np.testing.assert_allclose(final[:3], [2.5, 1.0, 1.0])  # gain, one step, last action
    np.testing.assert_allclose(obs[2, :3], [2.5, 0.0, 0.0])  # a fresh episode
    np.testing.assert_allclose(obs[[0, 1, 3], 1], 1.0)  # the others go on
    assert info["episode"]["r"][2] == pytest.approx(2.5) and info["episode"]["l"][2] == 1
    assert info["episode"]["r"][0] == 0 and info["episode"]["l"][0] == 0


def test_dummy_truncates_at_its_length():
    envs = paramix.VecEnv("dummy", 3, backend="cpu", params={"params": {"length": {"kind": "fixed", "value": 3}}})
    envs.reset(seed=0)
    a = held(envs, [0.25])
    for t in range(1, 7):
        obs, r, te, tr, info = envs.step(a)
        assert tr.all() == (t % 3 == 0) and not te.any()
        if t % 3 == 0:
            np.testing.assert_allclose(info["final_obs"][:, 1], 3.0)
            np.testing.assert_allclose(info["episode"]["r"], 0.75)
            np.testing.assert_array_equal(info["episode"]["l"], 3)


def test_episode_summaries_match_record_episode_statistics(backend):
    n = 16
    envs = paramix.VecEnv("pendulum", n, backend=backend, desync=True)
    rec = gym.wrappers.vector.RecordEpisodeStatistics(
        paramix.VecEnv("pendulum", n, backend=backend, desync=True, stats_key=None)
    )
    envs.reset(seed=21)
    rec.reset(seed=21)
    rng = np.random.default_rng(5)
    length = np.zeros(n, int)
    ret = np.zeros(n)
    ended_any = 0
    for _ in range(420):
        a = rng.uniform(-2, 2, size=(n, 1)).astype(np.float32)
        _, r, te, tr, info = envs.step(a)
        _, r2, _, _, info2 = rec.step(a)
        np.testing.assert_array_equal(r, r2)
        length += 1
        ret += r
        done = te | tr
        if done.any():
            ended_any += done.sum()
            ep, ep2 = info["episode"], info2["episode"]
            np.testing.assert_array_equal(info["_episode"], done)
            np.testing.assert_array_equal(info2["_episode"], done)
            np.testing.assert_array_equal(ep["l"][done], length[done])
            np.testing.assert_array_equal(ep2["l"][done], length[done])
            np.testing.assert_allclose(ep["r"][done], ret[done], rtol=1e-5)
            np.testing.assert_allclose(ep2["r"][done], ep["r"][done], rtol=1e-5)
            assert (ep["t"][done] >= 0).all() and (ep["t"][~done] == 0).all()
            assert "final_obs" in info2 and "episode" not in info2.get("final_info", {})
            length[done] = 0
            ret[done] = 0
    # desynchronised starts: first episodes shorter than 200, every env ended at least twice
    assert ended_any >= 2 * n
    assert len(rec.return_queue) == min(ended_any, 100)
