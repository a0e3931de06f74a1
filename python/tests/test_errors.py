"""Bad input raises ValueError or TypeError naming the argument and carrying the engine's
message; NaN actions are replaced, counted and warned about; nothing panics."""

import math
import warnings

import numpy as np
import pytest

import paramix
from conftest import held


def test_unknown_env():
    with pytest.raises(ValueError, match=r"env: unknown env `rocket`; known envs: octorotor, assist, pendulum, dummy"):
        paramix.VecEnv("rocket", 4)
    with pytest.raises(TypeError, match="env: expected str"):
        paramix.VecEnv(3, 4)


def test_num_envs():
    with pytest.raises(ValueError, match=r"num_envs: invalid number of envs N = 0: need at least one env"):
        paramix.VecEnv("pendulum", 0, backend="cpu")
    with pytest.raises(ValueError, match="num_envs: -1 is not ≥ 0"):
        paramix.VecEnv("pendulum", -1, backend="cpu")
    for bad in (2.0, "8", True, None):
        with pytest.raises(TypeError, match="num_envs: expected an int"):
            paramix.VecEnv("pendulum", bad, backend="cpu")
    # past the host memory budget: refused by the engine, with N and the budget
    with pytest.raises(ValueError, match=r"num_envs: N = 1073741824 envs need \d+ MiB .* allows \d+ MiB"):
        paramix.VecEnv("octorotor", 2**30, backend="cpu")
    with pytest.raises(ValueError, match=r"num_envs: invalid number of envs N = 4294967296: at most"):
        paramix.VecEnv("octorotor", 2**32, backend="cpu")


def test_num_envs_over_the_device_budget():
    from conftest import require_adapter

    require_adapter()
    with pytest.raises(ValueError, match=r"num_envs: N = 1073741824 envs need \d+ MiB .*allows \d+ MiB"):
        paramix.VecEnv("octorotor", 2**30, backend="wgpu")


def test_backend_and_adapter():
    with pytest.raises(ValueError, match="backend: `tpu` is not one of auto, wgpu, cpu, cpu-serial"):
        paramix.VecEnv("pendulum", 2, backend="tpu")
    with pytest.raises(RuntimeError, match="backend: no .*adapter"):
        paramix.VecEnv("pendulum", 2, backend="wgpu", adapter="no-such-adapter-xyz")
    with pytest.raises(RuntimeError, match="no-such-adapter-xyz"):
        paramix.VecEnv("pendulum", 2, backend="auto", adapter="no-such-adapter-xyz")
    assert paramix.VecEnv("pendulum", 2, backend="cpu-serial").adapter == "cpu-serial"


def test_action_shape_and_dtype():
    envs = paramix.VecEnv("octorotor", 3, backend="cpu")
    envs.reset()
    with pytest.raises(ValueError, match=r"actions: expected shape \(3, 4\) \(num_envs, action_dim\), got \(3, 3\)"):
        envs.step(np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match=r"actions: expected shape \(3, 4\)"):
        envs.step(np.zeros(12, np.float32))
    with pytest.raises(TypeError, match="actions: expected float32 .* got int64"):
        envs.step(np.ones((3, 4), np.int64))
    with pytest.raises(TypeError, match="actions: expected float32 .* got <U1"):
        envs.step([["a"] * 4] * 3)
    with pytest.raises(ValueError, match=r"actions: expected shape"):
        envs.step_k(np.zeros((2, 4), np.float32), 3)
    with pytest.raises(ValueError, match="k: invalid steps per dispatch: K must be ≥ 1"):
        envs.step_k(held(envs, [0.5, 0.1, 0.5, 0.1]), 0)
    with pytest.raises(TypeError, match="k: expected an int"):
        envs.step_k(held(envs, [0.5, 0.1, 0.5, 0.1]), 1.5)


def test_float64_and_strided_actions_are_converted():
    a32 = paramix.VecEnv("pendulum", 4, backend="cpu")
    a64 = paramix.VecEnv("pendulum", 4, backend="cpu")
    a32.reset(seed=1)
    a64.reset(seed=1)
    u = np.array([[0.3], [-1.2], [2.0], [0.0]])
    wide = np.zeros((4, 3))
    wide[:, 1] = u[:, 0]
    for act64 in (u, wide[:, 1:2], u.tolist()):
        o32, r32, *_ = a32.step(np.asarray(act64, dtype=np.float32))
        o64, r64, *_ = a64.step(act64)
        np.testing.assert_array_equal(o32, o64)
        np.testing.assert_array_equal(r32, r64)


def test_nan_actions_are_replaced_counted_and_warned():
    envs = paramix.VecEnv("pendulum", 4, backend="cpu")
    twin = paramix.VecEnv("pendulum", 4, backend="cpu")
    envs.reset(seed=2)
    twin.reset(seed=2)
    a = np.array([[0.5], [np.nan], [np.inf], [-1.0]], np.float32)
    with pytest.warns(paramix.NanActionWarning, match=r"actions: 2 NaN or infinite entries were replaced by the env's default action \[0.0\]"):
        obs, r, *_ = envs.step(a)
    assert envs.nan_actions() == 2
    # the replaced entries act as the default action (0 for the pendulum)
    obs2, r2, *_ = twin.step(np.array([[0.5], [0.0], [0.0], [-1.0]], np.float32))
    np.testing.assert_array_equal(obs, obs2)
    np.testing.assert_array_equal(r, r2)
    with pytest.warns(paramix.NanActionWarning, match="actions: 4 NaN"):
        envs.step_k(np.full((4, 1), np.nan, np.float32), 5)
    assert envs.nan_actions() == 6  # held actions are loaded, and counted, once per dispatch
    envs.reset()
    assert envs.nan_actions() == 6  # a count since the batch was built
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        envs.step(np.zeros((4, 1), np.float32))  # no warning for clean actions


def test_nan_actions_on_wgpu():
    from conftest import require_adapter

    require_adapter()
    envs = paramix.VecEnv("pendulum", 4, backend="wgpu")
    envs.reset()
    with pytest.warns(paramix.NanActionWarning, match="actions: 1 NaN"):
        envs.step(np.array([[0.5], [np.nan], [0.0], [0.0]], np.float32))
    assert envs.nan_actions() == 1


def test_bad_parameters(tmp_path):
    envs = paramix.VecEnv("octorotor", 2, backend="cpu")
    envs.reset()
    with pytest.raises(ValueError, match=r"params: invalid parameter `r9`: unknown parameter; this env has r1, r2, r3, r4, r5, r6, r7, r8, mass"):
        envs.set_params({"params": {"r9": {"kind": "fixed", "value": 1.0}}})
    with pytest.raises(ValueError, match=r"params: invalid parameter `r3`: inverted bounds: lo = 8 > hi = 3"):
        envs.set_params({"params": {"r3": {"kind": "uniform", "lo": 8.0, "hi": 3.0}}})
    with pytest.raises(ValueError, match=r"params: invalid parameter `mass`: values in \[-1, -1\] leave the valid range"):
        envs.set_params({"params": {"mass": {"kind": "fixed", "value": -1.0}}})
    with pytest.raises(ValueError, match=r"params\.params\.mass\.value: nan is not a finite number"):
        envs.set_params({"params": {"mass": {"kind": "fixed", "value": math.nan}}})
    with pytest.raises(ValueError, match="params: unknown variant `bogus`"):
        envs.set_params({"params": {"mass": {"kind": "bogus"}}})
    with pytest.raises(ValueError, match="params: unknown field `tabel`"):
        envs.set_params({"tabel": {}})
    with pytest.raises(ValueError, match="params: invalid parameter `table`: give a table or a grid, not both"):
        envs.set_params({"table": {"columns": ["r5"], "rows": [[1.0]]}, "grid": {"r6": [1.0]}})
    with pytest.raises(ValueError, match=r"params: invalid parameter `r5`: table row 1: 500 is not in the valid range"):
        envs.set_params({"table": {"columns": ["r5"], "rows": [[1.0], [500.0]]}})
    missing = tmp_path / "missing.toml"
    with pytest.raises(FileNotFoundError, match=f"params: no file {missing}"):
        envs.set_params(missing)
    with pytest.raises(TypeError, match="params: expected a mapping or the path"):
        envs.set_params(3)
    with pytest.raises(ValueError, match="params: invalid parameter `r9`"):
        paramix.VecEnv("octorotor", 2, backend="cpu", params={"params": {"r9": {"kind": "fixed", "value": 1.0}}})
    # nothing was applied by the refused calls
    envs.reset()
    np.testing.assert_allclose(envs.xi[:, :8], 1.0)  # × R0


def test_bad_xi():
    envs = paramix.VecEnv("octorotor", 2, backend="cpu")
    envs.reset()
    row = envs.xi[0]
    bad = row.copy()
    bad[2] = 1000.0
    with pytest.raises(ValueError, match=r"set_xi: invalid parameter `r3`: set_xi for env 1: 1000 is not in the valid range"):
        envs.set_xi([1], bad)
    bad[2] = np.nan
    with pytest.raises(ValueError, match=r"invalid parameter `r3`: set_xi for env 0: NaN"):
        envs.set_xi([0], bad)
    with pytest.raises(ValueError, match=r"indices: env 2 is not in this batch of N = 2"):
        envs.set_xi([2], row)
    with pytest.raises(ValueError, match=r"indices: env -1 is not in this batch"):
        envs.set_xi([-1], row)
    with pytest.raises(ValueError, match=r"rows: expected shape \(1, 9\)"):
        envs.set_xi([0], row[:5])
    with pytest.raises(TypeError, match="indices: expected a 1-D array of ints"):
        envs.set_xi([0.5], row)
    with pytest.raises(ValueError, match=r"indices: a bool mask needs shape \(2,\)"):
        envs.set_xi(np.array([True]), row)
    np.testing.assert_array_equal(envs.xi[0], row)


def test_bad_config(tmp_path):
    with pytest.raises(ValueError, match="config: unknown field `obs_eror`"):
        paramix.VecEnv("octorotor", 1, backend="cpu", config={"obs_eror": True})
    with pytest.raises(ValueError, match="config: it configures env `pendulum` but env = `octorotor`"):
        paramix.VecEnv("octorotor", 1, backend="cpu", config={"name": "pendulum"})
    missing = tmp_path / "env.toml"
    with pytest.raises(FileNotFoundError, match=f"config: no file {missing}"):
        paramix.VecEnv("octorotor", 1, backend="cpu", config=str(missing))
    with pytest.raises(ValueError, match=r"^invalid measure_sigma: 1 values for the 24 measurement signals"):
        paramix.VecEnv("octorotor", 1, backend="cpu", measure_steps=1, measure_sigma=[1.0])
    with pytest.raises(ValueError, match="^invalid measure_steps: 1099511627776 rows is more than a dispatch can hold"):
        paramix.VecEnv("octorotor", 1, backend="cpu", measure_steps=2**40)


def test_reset_arguments():
    envs = paramix.VecEnv("pendulum", 2, backend="cpu")
    with pytest.raises(ValueError, match=r"options: paramix resets every env and takes no options, got \['reset_mask'\]"):
        envs.reset(options={"reset_mask": np.ones(2, bool)})
    with pytest.raises(ValueError, match="seed: -1 is not in"):
        envs.reset(seed=-1)
    with pytest.raises(TypeError, match="seed: expected an int"):
        envs.reset(seed=[1, 2])
    with pytest.raises(RuntimeError, match="measurements: recording is off"):
        envs.measurements()
    with pytest.raises(RuntimeError, match="trace: tracing is off"):
        envs.trace()
