"""The extension's Cargo.lock agrees with the engine's: wgpu at the root's pin, and every
crate both lock files hold at versions the root locks too (so that the two builds share one target
directory's dependency builds)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def packages(lock: Path) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for name, version in re.findall(r'\[\[package\]\]\nname = "([^"]+)"\nversion = "([^"]+)"', lock.read_text()):
        out.setdefault(name, set()).add(version)
    return out


def test_the_lock_files_agree():
    root_lock, py_lock = ROOT / "Cargo.lock", ROOT / "python" / "Cargo.lock"
    if not (root_lock.is_file() and py_lock.is_file()):
        pytest.skip("not in a checkout")
    pin = re.search(r'^wgpu = \{ version = "=([^"]+)"', (ROOT / "Cargo.toml").read_text(), re.M).group(1)
    root, py = packages(root_lock), packages(py_lock)
    assert py["wgpu"] == root["wgpu"] == {pin}
    assert py["naga"] == root["naga"]
    # the root also locks the learner's crates (burn), so it may hold more versions of a crate
    differ = {name: (root[name], py[name]) for name in root.keys() & py.keys() if not py[name] <= root[name]}
    assert not differ, differ
    assert "pyo3" in py and "numpy" in py
