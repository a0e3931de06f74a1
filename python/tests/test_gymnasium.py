"""The gymnasium conventions: the info of a same-step autoreset is what gymnasium's own
`SyncVectorEnv(autoreset_mode=SAME_STEP)` with `RecordEpisodeStatistics` gives, and
gymnasium's vector wrappers run over a paramix batch."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

import paramix
from conftest import held


def _truncation_info(envs):
    envs.reset(seed=0)
    for _ in range(200):
        _, r, te, tr, info = envs.step(np.zeros((2, 1), np.float32))
    assert tr.all()
    return r, info


def test_info_has_gymnasiums_same_step_layout():
    theirs = gym.wrappers.vector.RecordEpisodeStatistics(
        gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")] * 2, autoreset_mode=AutoresetMode.SAME_STEP)
    )
    ours = paramix.VecEnv("pendulum", 2, backend="cpu")
    _, info_theirs = _truncation_info(theirs)
    r, info_ours = _truncation_info(ours)
    assert set(info_ours) == set(info_theirs)
    assert set(info_ours["episode"]) == set(info_theirs["episode"]) == {"r", "l", "t"}
    np.testing.assert_array_equal(info_ours["episode"]["l"], info_theirs["episode"]["l"])
    for key in ("_final_obs", "_final_info", "_episode"):
        np.testing.assert_array_equal(info_ours[key], info_theirs[key])
    # final_obs: one dense [N, obs_dim] array; per env it reads like gymnasium's object array
    for mine, other in zip(info_ours["final_obs"], info_theirs["final_obs"]):
        assert mine.shape == other.shape and mine.dtype == other.dtype


@pytest.mark.parametrize(
    "wrapper, kwargs",
    [
        ("RecordEpisodeStatistics", {}),
        ("NormalizeReward", {}),
        ("ClipAction", {}),
        ("RescaleAction", {"min_action": -1.0, "max_action": 1.0}),
        ("ClipReward", {"min_reward": -1.0, "max_reward": 1.0}),
        ("DictInfoToList", {}),
    ],
)
def test_gymnasium_vector_wrappers_run_over_a_batch(wrapper, kwargs):
    envs = getattr(gym.wrappers.vector, wrapper)(
        paramix.VecEnv("pendulum", 4, backend="cpu", desync=True, stats_key=None), **kwargs
    )
    obs, _ = envs.reset(seed=1)
    assert obs.shape == (4, 3)
    ended = 0
    rng = np.random.default_rng(0)
    for _ in range(210):
        a = rng.uniform(-1, 1, size=(4, 1)).astype(np.float32)  # inside every wrapper's space
        obs, r, te, tr, info = envs.step(a)
        assert obs.shape == (4, 3) and r.shape == (4,)
        ended += int((te | tr).sum())
    assert ended >= 4
    if wrapper == "ClipReward":
        assert (np.abs(r) <= 1).all()
    if wrapper == "DictInfoToList":
        assert isinstance(info, list) and len(info) == 4


def test_normalize_observation_refuses_same_step_envs_in_gymnasium_too():
    """A limitation of gymnasium's `VectorObservationWrapper`s, not of paramix: they refuse
    every same-step env, gymnasium's own `SyncVectorEnv` included."""
    theirs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")], autoreset_mode=AutoresetMode.SAME_STEP)
    for envs in (theirs, paramix.VecEnv("pendulum", 1, backend="cpu")):
        with pytest.raises(ValueError, match="NEXT_STEP or DISABLED"):
            gym.wrappers.vector.NormalizeObservation(envs)


def test_reset_and_step_are_deterministic_per_seed():
    """gymnasium's check_reset_seed_determinism and check_step_determinism, for a batch."""
    a = paramix.VecEnv("assist", 3, backend="cpu")
    b = paramix.VecEnv("assist", 3, backend="cpu")
    obs_a, info_a = a.reset(seed=123)
    obs_b, info_b = b.reset(seed=123)
    assert data_equivalence(obs_a, obs_b, exact=True) and data_equivalence(info_a, info_b)
    act = np.random.default_rng(0).uniform(-1, 1, size=(3, a.action_dim)).astype(np.float32)
    for _ in range(5):
        sa, sb = a.step(act), b.step(act)
        for x, y in zip(sa[:4], sb[:4]):
            assert data_equivalence(x, y, exact=True)
    obs_c, _ = a.reset(seed=123)
    assert data_equivalence(obs_a, obs_c, exact=True)
    # the returned arrays are not reused by the next step
    first = a.step(act)[0]
    kept = first.copy()
    a.step(act)
    np.testing.assert_array_equal(first, kept)


def test_actions_from_the_action_space_sample():
    envs = paramix.VecEnv("octorotor", 8, backend="cpu", config={"decision": {"every": 10}})
    envs.reset(seed=0)
    envs.action_space.seed(0)
    a = envs.action_space.sample()
    assert a.dtype == np.float32 and a.shape == (8, 4)
    obs, r, *_ = envs.step(a)
    assert envs.observation_space.contains(obs)
    assert np.isfinite(r).all()
    envs.step(held(envs, envs.action_default))
