"""`paramix.VecEnv`: a batch of paramix envs as a gymnasium `VectorEnv` (same-step autoreset)."""

from __future__ import annotations

import json
import math
import numbers
import os
import time
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import gymnasium as gym
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from . import _native

__all__ = ["VecEnv", "Rollout", "EnvSpec", "NanActionWarning", "env_names", "default_spec"]

BACKENDS = ("auto", "wgpu", "cpu", "cpu-serial")


class NanActionWarning(RuntimeWarning):
    """Action entries that were NaN or infinite: the engine replaced them by the env's
    default action (and counts them, see `VecEnv.nan_actions`)."""


class Rollout(NamedTuple):
    """What `VecEnv.step_k` returns."""

    #: Per env, the sum of rewards over the K steps, float32 `[N]`.
    reward_sum: np.ndarray
    #: Per env, the number of episodes that ended during the K steps, uint32 `[N]`.
    episodes: np.ndarray
    #: The last episode that ended in each env during the K steps: a dict of `[N]` arrays
    #: `r`, `l`, `inner_steps`, `metric_sum`, `metric_mean`, `aux`, `terminated` and `mask`
    #: (`episodes > 0`); entries where `mask` is False are 0.
    last_episode: dict


class EnvSpec(dict):
    """The env's interface as `paramix spec --env NAME --json` prints it (for this batch's
    configuration), with unbounded limits as ±inf instead of JSON's null. A dict; its `id`
    (``paramix/<env>``) is what gymnasium shows where it expects a registered spec."""

    @property
    def id(self) -> str:
        return f"paramix/{self['name']}"

    #: gymnasium reads this from a registered spec: paramix envs are deterministic per seed.
    nondeterministic = False


def _unbounded(spec: dict) -> dict:
    for group in ("obs", "action", "trace", "measure"):
        for f in spec.get(group, []):
            if f.get("lo") is None:
                f["lo"] = -math.inf
            if f.get("hi") is None:
                f["hi"] = math.inf
    return spec


def env_names() -> list[str]:
    """The envs the engine knows."""
    return list(_native.env_names())


def default_spec(env: str) -> EnvSpec:
    """The spec of `env` with its default configuration."""
    _check_type("env", env, str)
    return EnvSpec(_unbounded(json.loads(_native.default_spec_json(env))))


def _check_type(name: str, value: Any, types: type | tuple, what: str | None = None) -> None:
    if not isinstance(value, types) or (isinstance(value, bool) and bool not in _tuple(types)):
        raise TypeError(
            f"{name}: expected {what or _names(types)}, got {type(value).__name__} {value!r}"
        )


def _tuple(t):
    return t if isinstance(t, tuple) else (t,)


def _names(types) -> str:
    return " or ".join(t.__name__ for t in _tuple(types))


def _int(name: str, value: Any, lo: int = 0, hi: int | None = None) -> int:
    _check_type(name, value, numbers.Integral, "an int")
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        rng = f"≥ {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name}: {v} is not {rng}")
    return v


def _plain(value: Any, where: str) -> Any:
    """`value` as JSON-ready Python data (NumPy scalars and arrays included); a non-finite
    float is refused with the key path that holds it."""
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: keys must be str, got {type(k).__name__} {k!r}")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{where}: {v} is not a finite number")
        return v
    if value is None or isinstance(value, str):
        return value
    raise TypeError(f"{where}: {type(value).__name__} {value!r} is not a number, string, list or mapping")


def _param_file(params: Mapping) -> str:
    """A parameter mapping (the TOML parameter file's structure) as JSON for the engine.
    `grid` may also be a mapping of parameter → values (axes in the mapping's order)."""
    p = _plain(params, "params")
    grid = p.get("grid")
    if isinstance(grid, Mapping):
        p["grid"] = [{"param": k, "values": v} for k, v in grid.items()]
    return json.dumps(p)


def _json_or_path(name: str, value: Any, to_json) -> tuple[str | None, str | None]:
    if value is None:
        return None, None
    if isinstance(value, Mapping):
        return to_json(value), None
    if isinstance(value, (str, os.PathLike)):
        path = os.fspath(value)
        if not isinstance(path, str):
            raise TypeError(f"{name}: a path must be text, got {path!r}")
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{name}: no file {path}")
        return None, path
    raise TypeError(
        f"{name}: expected a mapping or the path of a TOML/JSON file, got {type(value).__name__}"
    )


class VecEnv(gym.vector.VectorEnv):
    """`num_envs` paramix envs stepped in lock-step by the engine, on the wgpu adapter (WGSL
    compute shaders) or the CPU twin, each env under its own system parameters ξ.

    Autoreset is same-step: an env that ends is reset within the step that ended it, so the
    returned obs is already its next episode's first and the last obs is in
    ``info["final_obs"]``. See docs/python.md for every argument, attribute and info key.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        env: str,
        num_envs: int,
        *,
        seed: int = 0,
        backend: str = "auto",
        params: Mapping | str | os.PathLike | None = None,
        config: Mapping | str | os.PathLike | None = None,
        adapter: str | None = None,
        measure_steps: int = 0,
        measure_sigma: Sequence[float] | None = None,
        trace_envs: int = 0,
        trace_steps: int = 0,
        desync: bool = False,
        env_offset: int = 0,
        stats_key: str | None = "episode",
    ) -> None:
        _check_type("env", env, str)
        num_envs = _int("num_envs", num_envs)
        self._seed = _int("seed", seed, 0, 2**64 - 1)
        _check_type("backend", backend, str)
        if backend not in BACKENDS:
            raise ValueError(f"backend: `{backend}` is not one of {', '.join(BACKENDS)}")
        if adapter is not None:
            _check_type("adapter", adapter, str)
        measure_steps = _int("measure_steps", measure_steps)
        trace_envs = _int("trace_envs", trace_envs)
        trace_steps = _int("trace_steps", trace_steps)
        env_offset = _int("env_offset", env_offset)
        _check_type("desync", desync, bool)
        if stats_key is not None:
            _check_type("stats_key", stats_key, str)
        sigma = None
        if measure_sigma is not None:
            sigma = [float(s) for s in _plain(list(measure_sigma), "measure_sigma")]
        params_json, params_path = _json_or_path("params", params, _param_file)
        config_json, config_path = _json_or_path(
            "config", config, lambda c: json.dumps(_plain(c, "config"))
        )

        self._native = _native.Engine(
            env,
            num_envs,
            backend,
            adapter=adapter,
            config_json=config_json,
            config_path=config_path,
            params_json=params_json,
            params_path=params_path,
            measure_steps=measure_steps,
            measure_sigma=sigma,
            trace_envs=trace_envs,
            trace_steps=trace_steps,
            desync=desync,
            env_offset=env_offset,
        )
        self.num_envs = num_envs
        self.spec = EnvSpec(_unbounded(json.loads(self._native.spec_json)))
        self.env_name = env
        self.backend = self._native.backend
        self.adapter = self._native.adapter
        self.measure_steps = measure_steps
        self.trace_envs = trace_envs
        self.stats_key = stats_key
        self.obs_dim = len(self.spec["obs"])
        self.action_dim = len(self.spec["action"])
        self.param_names = [p["name"] for p in self.spec["params"]]
        self.action_default = np.asarray(self.spec["action_default"], dtype=np.float32)
        self.single_observation_space = gym.spaces.Box(
            low=np.array([f["lo"] for f in self.spec["obs"]], dtype=np.float32),
            high=np.array([f["hi"] for f in self.spec["obs"]], dtype=np.float32),
            dtype=np.float32,
        )
        self.single_action_space = gym.spaces.Box(
            low=np.array([f["lo"] for f in self.spec["action"]], dtype=np.float32),
            high=np.array([f["hi"] for f in self.spec["action"]], dtype=np.float32),
            dtype=np.float32,
        )
        self._observation_space = None
        self._action_space = None
        self._reset_done = False
        self._seed_rng = np.random.default_rng(self._seed)
        self._episode_start = np.full(num_envs, time.perf_counter())

    # The batched spaces hold [N, dim] bounds: built when first asked for.
    @property
    def observation_space(self) -> gym.spaces.Box:
        if self._observation_space is None:
            self._observation_space = batch_space(self.single_observation_space, self.num_envs)
        return self._observation_space

    @observation_space.setter
    def observation_space(self, space) -> None:
        self._observation_space = space

    @property
    def action_space(self) -> gym.spaces.Box:
        if self._action_space is None:
            self._action_space = batch_space(self.single_action_space, self.num_envs)
        return self._action_space

    @action_space.setter
    def action_space(self, space) -> None:
        self._action_space = space

    def __repr__(self) -> str:
        return f"paramix.VecEnv({self.env_name}, num_envs={self.num_envs}, backend={self.backend}: {self.adapter})"

    # ------------------------------------------------------------------ the gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets every env. `seed` None: the constructor's seed on the first reset, then a
        new seed drawn from a generator seeded with the last explicit seed (so a sequence
        of resets is reproducible). Returns obs float32 `[N, obs_dim]` and an empty info."""
        if seed is not None:
            seed = _int("seed", seed, 0, 2**64 - 1)
        if options:
            raise ValueError(
                f"options: paramix resets every env and takes no options, got {sorted(options)}"
            )
        super().reset(seed=seed)
        if seed is not None:
            self._seed = seed
            self._seed_rng = np.random.default_rng(seed)
        elif self._reset_done:
            self._seed = int(self._seed_rng.integers(0, 2**63))
        self._reset_done = True
        obs = self._native.reset(self._seed)
        self._episode_start = np.full(self.num_envs, time.perf_counter())
        return obs, {}

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One agent step of every env; see the class and docs/python.md for the info keys."""
        a = self._actions(actions)
        obs, reward, terminated, truncated, final_obs, ended, nan = self._native.step(a)
        if nan:
            self._warn_nan(nan)
        info: dict[str, Any] = {}
        if ended is not None:
            mask = ended["mask"]
            info["final_obs"] = final_obs
            info["_final_obs"] = mask
            final = {}
            for key in ("metric_sum", "metric_mean", "aux", "inner_steps"):
                final[key] = ended[key]
                final["_" + key] = mask
            info["final_info"] = final
            info["_final_info"] = mask
            if self.stats_key is not None:
                info[self.stats_key] = {
                    "r": ended["r"],
                    "l": ended["l"],
                    "t": self._episode_times(mask),
                }
                info["_" + self.stats_key] = mask
        return obs, reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        """Frees the batch; later calls raise RuntimeError."""
        native = getattr(self, "_native", None)
        if native is not None:
            native.close()

    # ------------------------------------------------------------------ beyond gymnasium

    def step_k(self, actions, k: int) -> Rollout:
        """K agent steps with `actions` held, in one dispatch of the engine (no round trip
        to Python per step): the fast path. Envs autoreset as in `step`; the obs after the
        K steps are not returned (the next `step` goes on from them)."""
        a = self._actions(actions)
        k = _int("k", k, 0, 2**32 - 1)
        reward_sum, episodes, last, nan = self._native.step_k(a, k)
        if nan:
            self._warn_nan(nan)
        self._episode_times(last["mask"], want=False)
        return Rollout(reward_sum, episodes, last)

    @property
    def xi(self) -> np.ndarray:
        """Every env's system parameters, float32 `[N, P]` in `param_names` order and the
        spec's units, read from the engine."""
        return self._native.xi()

    def set_xi(self, indices, rows) -> None:
        """Overwrites ξ of the envs `indices` (an int, a sequence or array of ints, or a bool
        mask `[N]`) with `rows` (`[len(indices), P]`, or one row `[P]` for all of them). The
        physics uses them from the next step on, without a reset; a later reset draws ξ
        afresh unless the parameter set has `resample_on_reset = False`."""
        idx = self._indices(indices)
        p = len(self.param_names)
        try:
            r = np.asarray(rows)
        except Exception as e:  # noqa: BLE001 - anything numpy cannot read
            raise TypeError(f"rows: not an array of numbers ({e})") from None
        if r.dtype.kind not in "fiu":
            raise TypeError(f"rows: expected numbers, got dtype {r.dtype}")
        if r.shape == (p,):
            r = np.broadcast_to(r, (len(idx), p))
        if r.shape != (len(idx), p):
            raise ValueError(
                f"rows: expected shape ({len(idx)}, {p}) for {len(idx)} indices and the "
                f"parameters {self.param_names}, got {r.shape}"
            )
        self._native.set_xi(idx, np.ascontiguousarray(r, dtype=np.float32))

    def set_params(self, params: Mapping | str | os.PathLike, *, replace: bool = False) -> None:
        """Applies parameter distributions, a table or a grid (the structure of a TOML
        parameter file, as a mapping, or the path of a TOML/JSON file) over the batch's
        current set, or over every parameter fixed at its default with `replace=True`. Each
        env draws from the new set at its next reset (`reset()` for all at once)."""
        _check_type("replace", replace, bool)
        if params is None:
            raise TypeError("params: expected a mapping or the path of a TOML/JSON file, got None")
        params_json, params_path = _json_or_path("params", params, _param_file)
        self._native.set_params(params_json, params_path, replace)

    @property
    def params(self) -> dict:
        """The parameter set the next draws use, in the parameter file's structure."""
        return json.loads(self._native.params_json())

    def measurements(self) -> np.ndarray:
        """The sensor signals every env recorded over the last dispatch's first
        `measure_steps` inner steps, float32 `[measure_steps, N, M]` (inner step, env,
        signal; the signals are `spec["measure"]`)."""
        if self.measure_steps == 0:
            raise RuntimeError(
                "measurements: recording is off; build the VecEnv with measure_steps=S"
            )
        return self._native.measurements()

    def trace(self) -> np.ndarray:
        """Trace rows of the last dispatch for envs `[0, trace_envs)`, float32
        `[t, trace_envs, len(spec["trace"])]`."""
        if self.trace_envs == 0:
            raise RuntimeError("trace: tracing is off; build the VecEnv with trace_envs and trace_steps")
        return self._native.trace(self.trace_envs)

    def nan_actions(self) -> int:
        """NaN or infinite action entries the engine has replaced by the default action since
        the batch was built."""
        return self._native.nan_actions()

    def snapshot(self) -> bytes:
        """Every env's state, ξ, parameters and bookkeeping, the seed and the NaN count; the
        same bytes restore on either backend."""
        return self._native.snapshot()

    def restore(self, data: bytes) -> None:
        """Puts back what `snapshot` returned (same env, same N)."""
        _check_type("data", data, (bytes, bytearray, memoryview))
        self._native.restore(bytes(data))

    # ------------------------------------------------------------------ helpers

    def _actions(self, actions) -> np.ndarray:
        a = actions
        if not isinstance(a, np.ndarray):
            try:
                a = np.asarray(a)
            except Exception as e:  # noqa: BLE001 - anything numpy cannot read
                raise TypeError(f"actions: not an array of numbers ({e})") from None
        if a.dtype != np.float32:
            if a.dtype.kind != "f":
                raise TypeError(
                    f"actions: expected float32 (other float dtypes are converted), got {a.dtype}"
                )
            a = a.astype(np.float32)
        shape = (self.num_envs, self.action_dim)
        if a.shape != shape:
            raise ValueError(f"actions: expected shape {shape} (num_envs, action_dim), got {a.shape}")
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        return a

    def _indices(self, indices) -> np.ndarray:
        if isinstance(indices, numbers.Integral) and not isinstance(indices, bool):
            indices = [indices]
        try:
            i = np.asarray(indices)
        except Exception as e:  # noqa: BLE001
            raise TypeError(f"indices: not an array of ints ({e})") from None
        if i.dtype == np.bool_:
            if i.shape != (self.num_envs,):
                raise ValueError(f"indices: a bool mask needs shape ({self.num_envs},), got {i.shape}")
            i = np.flatnonzero(i)
        if i.size == 0:
            i = i.astype(np.int64)
        if i.dtype.kind not in "iu" or i.ndim != 1:
            raise TypeError(f"indices: expected a 1-D array of ints, got {i.dtype} of shape {i.shape}")
        if (i < 0).any() or (i >= self.num_envs).any():
            bad = i[(i < 0) | (i >= self.num_envs)][0]
            raise ValueError(f"indices: env {bad} is not in this batch of N = {self.num_envs}")
        return np.ascontiguousarray(i, dtype=np.uint64)

    def _episode_times(self, mask: np.ndarray, *, want: bool = True) -> np.ndarray | None:
        """Wall seconds of the episodes that ended (`mask`), whose envs start a new one now."""
        now = time.perf_counter()
        ended = np.flatnonzero(mask)
        t = None
        if want:
            t = np.zeros(self.num_envs)
            t[ended] = np.round(now - self._episode_start[ended], 6)
        self._episode_start[ended] = now
        return t

    def _warn_nan(self, count: int) -> None:
        warnings.warn(
            f"actions: {count} NaN or infinite entries were replaced by the env's default "
            f"action {self.action_default.tolist()} (VecEnv.nan_actions() counts them)",
            NanActionWarning,
            stacklevel=3,
        )
