"""Spaces, shapes and dtypes, and the spec against `paramix spec --json`."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_space_limit
from gymnasium.utils.passive_env_checker import check_space, _check_box_action_space, _check_box_observation_space
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import paramix
from conftest import held, run_json

ENVS = ["octorotor", "assist", "pendulum", "dummy"]


def _inf(spec):
    """The CLI's JSON with null bounds read as the infinities they stand for."""
    for group in ("obs", "action", "trace", "measure"):
        for f in spec[group]:
            f["lo"] = -math.inf if f["lo"] is None else f["lo"]
            f["hi"] = math.inf if f["hi"] is None else f["hi"]
    return spec


@pytest.mark.parametrize("name", ENVS)
def test_spaces_follow_the_spec(name):
    envs = paramix.VecEnv(name, 5, backend="cpu")
    spec = envs.spec
    assert envs.num_envs == 5
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs_space, act_space = envs.single_observation_space, envs.single_action_space
    for space, fields in ((obs_space, spec["obs"]), (act_space, spec["action"])):
        assert isinstance(space, gym.spaces.Box)
        assert space.dtype == np.float32
        assert space.shape == (len(fields),)
        np.testing.assert_array_equal(space.low, np.array([f["lo"] for f in fields], np.float32))
        np.testing.assert_array_equal(space.high, np.array([f["hi"] for f in fields], np.float32))
    assert envs.observation_space == batch_space(obs_space, 5)
    assert envs.action_space == batch_space(act_space, 5)
    assert envs.observation_space.shape == (5, len(spec["obs"]))
    assert envs.action_space.shape == (5, len(spec["action"]))
    # gymnasium's own checks of a Box observation and action space
    check_space(obs_space, "observation", _check_box_observation_space)
    check_space(act_space, "action", _check_box_action_space)
    check_space_limit(obs_space, "observation")
    check_space_limit(act_space, "action")
    assert envs.param_names == [p["name"] for p in spec["params"]]
    assert envs.spec.id == f"paramix/{name}"


def test_unbounded_entries_are_infinite():
    envs = paramix.VecEnv("assist", 2, backend="cpu")
    hi = envs.single_observation_space.high
    assert np.isinf(hi).any(), "the assist env has unbounded observations"
    assert all(math.isinf(f["hi"]) for f, h in zip(envs.spec["obs"], hi) if np.isinf(h))
    assert not envs.single_observation_space.is_bounded()


@pytest.mark.parametrize("name", ENVS)
def test_reset_and_step_shapes_and_dtypes(name, backend):
    n = 6
    envs = paramix.VecEnv(name, n, backend=backend)
    obs, info = envs.reset(seed=3)
    assert info == {}
    assert obs.dtype == np.float32 and obs.shape == (n, envs.obs_dim)
    assert obs.flags.c_contiguous
    assert envs.observation_space.contains(obs)
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(envs.action_space.low, envs.action_space.high).astype(np.float32)
        obs, reward, terminated, truncated, info = envs.step(a)
        assert obs.dtype == np.float32 and obs.shape == (n, envs.obs_dim)
        assert reward.dtype == np.float32 and reward.shape == (n,)
        assert terminated.dtype == np.bool_ and terminated.shape == (n,)
        assert truncated.dtype == np.bool_ and truncated.shape == (n,)
        assert np.isfinite(reward).all()
        assert envs.observation_space.contains(obs)
        ended = terminated | truncated
        if ended.any():
            assert info["final_obs"].shape == (n, envs.obs_dim)
            assert info["final_obs"].dtype == np.float32
            np.testing.assert_array_equal(info["_final_obs"], ended)
            np.testing.assert_array_equal(info["_episode"], ended)
            assert info["episode"]["l"].dtype == np.int32
            assert info["episode"]["r"].dtype == np.float32
        else:
            assert "final_obs" not in info and "episode" not in info


@pytest.mark.parametrize("name", ENVS)
def test_spec_is_what_the_cli_prints(name, paramix_bin):
    (cli,) = run_json(paramix_bin, "spec", "--env", name, "--json")
    assert paramix.VecEnv(name, 1, backend="cpu").spec == _inf(cli)
    assert paramix.default_spec(name) == _inf(cli)


def test_spec_follows_the_config(tmp_path):
    plain = paramix.VecEnv("octorotor", 1, backend="cpu")
    with_error = paramix.VecEnv("octorotor", 1, backend="cpu", config={"obs_error": True})
    assert plain.obs_dim == 8 and with_error.obs_dim == 11
    assert with_error.single_observation_space.shape == (11,)
    assert [f["unit"] for f in with_error.spec["obs"][8:]] == ["m", "m", "m"]
    # an env config file, as `paramix eval --env-config` reads one
    path = tmp_path / "env.toml"
    path.write_text('name = "octorotor"\nobs_error = true\n[params.params]\nr3 = { kind = "fixed", value = 8.0 }\n')
    from_file = paramix.VecEnv("octorotor", 2, backend="cpu", config=path)
    from_file.reset()
    assert from_file.obs_dim == 11
    assert (from_file.xi[:, from_file.param_names.index("r3")] == 8.0).all()


def test_env_names():
    assert paramix.env_names() == ENVS


def test_repr_names_the_env_and_backend():
    envs = paramix.VecEnv("pendulum", 3, backend="cpu")
    assert repr(envs).startswith("paramix.VecEnv(pendulum, num_envs=3, backend=cpu")
    assert envs.backend == "cpu" and envs.adapter.startswith("cpu-")


def test_auto_backend_takes_the_adapter_when_there_is_one():
    from conftest import adapter_error

    envs = paramix.VecEnv("dummy", 2)
    assert envs.backend == ("wgpu" if adapter_error() is None else "cpu")


def test_close_frees_the_batch():
    envs = paramix.VecEnv("dummy", 2, backend="cpu")
    envs.reset()
    envs.close()
    assert envs.closed
    with pytest.raises(RuntimeError, match="closed"):
        envs.step(held(envs, [0.0]))
