"""Fixtures: the backends to test on, and the `paramix` binary to compare with.

`PARAMIX_REQUIRE_ADAPTER=1` makes a missing wgpu adapter a failure instead of a skip (CI has
the software adapter); `PARAMIX_BIN` names the binary (default: the repository's
`target/release/paramix`), and `PARAMIX_REQUIRE_BIN=1` makes its absence a failure.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import paramix

REPO = Path(__file__).resolve().parents[2]


@functools.lru_cache(maxsize=None)
def adapter_error() -> str | None:
    try:
        paramix.VecEnv("dummy", 1, backend="wgpu")
    except RuntimeError as e:
        return str(e)
    return None


def require_adapter() -> None:
    err = adapter_error()
    if err is not None:
        if os.environ.get("PARAMIX_REQUIRE_ADAPTER") == "1":
            pytest.fail(f"PARAMIX_REQUIRE_ADAPTER=1 but no wgpu adapter opens: {err}")
        pytest.skip(f"no wgpu adapter: {err}")


@pytest.fixture(params=["cpu", "wgpu"])
def backend(request) -> str:
    """Each test that takes it runs on the CPU twin and on the wgpu adapter."""
    if request.param == "wgpu":
        require_adapter()
    return request.param


@pytest.fixture(scope="session")
def paramix_bin() -> Path:
    path = Path(os.environ.get("PARAMIX_BIN", REPO / "target" / "release" / "paramix"))
    if not path.is_file():
        msg = f"the paramix binary is not at {path} (cargo build --release, or set PARAMIX_BIN)"
        if os.environ.get("PARAMIX_REQUIRE_BIN") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def run_json(binary: Path, *args: str) -> list[dict]:
    """Runs the binary and parses its JSON lines."""
    out = subprocess.run(
        [str(binary), *args], check=True, capture_output=True, text=True, timeout=600
    ).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def held(envs: paramix.VecEnv, action) -> np.ndarray:
    """One action for every env, [N, action_dim] float32."""
    return np.tile(np.asarray(action, dtype=np.float32), (envs.num_envs, 1))
