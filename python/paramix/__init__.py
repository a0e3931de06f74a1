"""paramix: thousands to millions of robot-control envs, each under its own randomised
physical parameters, stepped in WGSL compute shaders (wgpu) or on the engine's Rust CPU
twin, as a gymnasium `VectorEnv`.

    import numpy as np, paramix
    envs = paramix.VecEnv("pendulum", 4096, seed=0)
    obs, info = envs.reset()
    obs, reward, terminated, truncated, info = envs.step(np.zeros((4096, 1), np.float32))
"""

from ._native import __engine_version__
from ._vec_env import EnvSpec, NanActionWarning, Rollout, VecEnv, default_spec, env_names

__version__ = __engine_version__

__all__ = [
    "VecEnv",
    "Rollout",
    "EnvSpec",
    "NanActionWarning",
    "env_names",
    "default_spec",
    "__version__",
]
