"""Seeds: the same seed gives the same trajectories, another seed others; env i does not
depend on the batch size; the CPU twin and the wgpu kernel agree."""

import numpy as np
import pytest

import paramix


def _run(envs, steps, seed=0, action_seed=1):
    obs, _ = envs.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(action_seed)
    for _ in range(steps):
        a = rng.uniform(-2, 2, size=(envs.num_envs, 1)).astype(np.float32)
        obs, r, te, tr, info = envs.step(a)
        out += [obs, r, te, tr]
        if "final_obs" in info:
            m = info["_final_obs"]
            out += [info["final_obs"][m], info["episode"]["r"], info["episode"]["l"]]
    return out


def _equal(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_same_seed_same_trajectories(backend):
    kw = dict(backend=backend, desync=True)
    a = _run(paramix.VecEnv("pendulum", 32, **kw), 260, seed=7)
    b = _run(paramix.VecEnv("pendulum", 32, **kw), 260, seed=7)
    _equal(a, b)
    assert any(x.dtype == np.float32 and x.ndim == 2 and len(x) for x in a[4:]), "episodes ended"


def test_different_seeds_differ(backend):
    envs = paramix.VecEnv("pendulum", 16, backend=backend)
    a, _ = envs.reset(seed=1)
    b, _ = envs.reset(seed=2)
    assert not np.allclose(a, b)
    c, _ = envs.reset(seed=1)
    np.testing.assert_array_equal(a, c)


def test_seed_none_continues_reproducibly():
    def seq():
        envs = paramix.VecEnv("pendulum", 8, backend="cpu", seed=5)
        return [envs.reset()[0] for _ in range(3)]

    first, second = seq(), seq()
    _equal(first, second)
    np.testing.assert_array_equal(first[0], paramix.VecEnv("pendulum", 8, backend="cpu").reset(seed=5)[0])
    assert not np.allclose(first[0], first[1]) and not np.allclose(first[1], first[2])


def test_env_i_does_not_depend_on_the_batch_size(backend):
    small = paramix.VecEnv("pendulum", 4, backend=backend)
    big = paramix.VecEnv("pendulum", 64, backend=backend)
    o_small, _ = small.reset(seed=11)
    o_big, _ = big.reset(seed=11)
    np.testing.assert_array_equal(o_small, o_big[:4])
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-2, 2, size=(64, 1)).astype(np.float32)
        o_small, r_small, *_ = small.step(a[:4].copy())
        o_big, r_big, *_ = big.step(a)
        np.testing.assert_array_equal(o_small, o_big[:4])
        np.testing.assert_array_equal(r_small, r_big[:4])


def test_cpu_twin_and_wgpu_kernel_agree():
    from conftest import require_adapter

    require_adapter()
    cpu = paramix.VecEnv("pendulum", 64, backend="cpu")
    gpu = paramix.VecEnv("pendulum", 64, backend="wgpu")
    o_cpu, _ = cpu.reset(seed=4)
    o_gpu, _ = gpu.reset(seed=4)
    np.testing.assert_allclose(o_cpu, o_gpu, atol=1e-6)
    rng = np.random.default_rng(2)
    for _ in range(40):
        a = rng.uniform(-2, 2, size=(64, 1)).astype(np.float32)
        o_cpu, r_cpu, *_ = cpu.step(a)
        o_gpu, r_gpu, *_ = gpu.step(a)
        # the pendulum is chaotic: the documented free-running tolerance over 40 steps
        np.testing.assert_allclose(o_cpu, o_gpu, atol=1e-3)
        np.testing.assert_allclose(r_cpu, r_gpu, rtol=1e-3, atol=1e-3)
    np.testing.assert_array_equal(cpu.xi, gpu.xi)


@pytest.mark.parametrize("name", ["octorotor", "assist", "dummy"])
def test_snapshot_restores_on_the_other_backend(name):
    from conftest import held, require_adapter

    require_adapter()
    cpu = paramix.VecEnv(name, 8, backend="cpu")
    cpu.reset(seed=3)
    a = held(cpu, cpu.action_default)
    cpu.step(a)
    snap = cpu.snapshot()
    after_cpu = cpu.step(a)
    gpu = paramix.VecEnv(name, 8, backend="wgpu")
    gpu.restore(snap)
    after_gpu = gpu.step(a)
    for x, y in zip(after_cpu[:4], after_gpu[:4]):
        np.testing.assert_allclose(x, y, rtol=1e-3, atol=1e-3)
    with pytest.raises(ValueError, match="snapshot"):
        paramix.VecEnv(name, 9, backend="cpu").restore(snap)
