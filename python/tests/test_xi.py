"""ξ as data: reading and writing it, and parameter sets (distributions, tables, grids)
applied through `set_params`, checked against `paramix fly`."""

import itertools

import numpy as np
import pytest

import paramix
from conftest import held, run_json

NOMINAL = [0.5, 0.1, 0.5, 0.1]


def test_xi_holds_the_defaults():
    envs = paramix.VecEnv("octorotor", 3, backend="cpu")
    envs.reset()
    xi = envs.xi
    assert xi.dtype == np.float32 and xi.shape == (3, 9)
    assert envs.param_names == [f"r{i}" for i in range(1, 9)] + ["mass"]
    defaults = [p["default"] for p in envs.spec["params"]]
    np.testing.assert_allclose(xi, np.tile(defaults, (3, 1)))


def _faulted_flight(backend, **kw):
    """One octorotor, r3 = 7.17 written through set_xi after the reset, nominal gains, one
    20 s flight (one agent step), with its trajectory traced."""
    envs = paramix.VecEnv(
        "octorotor", 1, backend=backend, config={"obs_error": True}, trace_envs=1, trace_steps=2000, **kw
    )
    envs.reset(seed=0)
    xi = envs.xi
    xi[0, envs.param_names.index("r3")] = 7.17
    envs.set_xi([0], xi)
    np.testing.assert_allclose(envs.xi[0], xi[0])
    _, reward, te, tr, info = envs.step(held(envs, NOMINAL))
    return envs, reward, te, tr, info


@pytest.mark.parametrize("backend_arg", ["cpu", "wgpu"])
def test_set_xi_flies_as_paramix_fly_with_the_fault(backend_arg, paramix_bin, request):
    if backend_arg == "wgpu":
        from conftest import require_adapter

        require_adapter()
    (cli,) = run_json(paramix_bin, "fly", "--fault", "3:7.17", "--json", "--backend", backend_arg)
    envs, reward, te, tr, info = _faulted_flight(backend_arg)
    assert tr[0] and not te[0] and not cli["terminated"]
    assert info["final_info"]["inner_steps"][0] == cli["steps"] == 2000
    assert info["final_info"]["metric_mean"][0] == pytest.approx(cli["mean_tracking_error"], rel=2e-6)
    assert info["episode"]["r"][0] == pytest.approx(cli["return"], rel=2e-6)
    assert reward[0] == pytest.approx(cli["return"], rel=2e-6)
    # the final state: the trace's last row, and the tracking error in the last obs
    trace = envs.trace()
    cols = [f["name"] for f in envs.spec["trace"]]
    xyz = trace[-1, 0, [cols.index("x"), cols.index("y"), cols.index("z")]]
    np.testing.assert_allclose(xyz, cli["final_position"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.array([5.0, 5.0, 0.0]) - info["final_obs"][0, 8:11], cli["final_position"], atol=1e-5)
    # and the fault matters: the nominal flight tracks better
    nominal = paramix.VecEnv("octorotor", 1, backend=backend_arg)
    nominal.reset(seed=0)
    *_, info0 = nominal.step(held(nominal, NOMINAL))
    assert info0["final_info"]["metric_mean"][0] < 0.9 * cli["mean_tracking_error"]


def test_set_xi_mid_flight_changes_the_rest_of_it():
    cfg = {"decision": {"every": 100}}
    a = paramix.VecEnv("octorotor", 2, backend="cpu", config=cfg)
    a.reset(seed=0)
    act = held(a, NOMINAL)
    r_first, *_ = a.step(act)[1:2]
    xi = a.xi
    xi[1, a.param_names.index("r5")] = 9.0
    a.set_xi(1, xi[1])  # one row for one env, written between two steps
    _, r, *_ = a.step(act)
    assert r_first[0] == r_first[1]
    assert r[0] != r[1]
    np.testing.assert_allclose(a.xi[1, a.param_names.index("r5")], 9.0)


def test_set_xi_accepts_masks_and_broadcast_rows():
    envs = paramix.VecEnv("pendulum", 4, backend="cpu")
    envs.reset()
    envs.set_xi(np.array([True, False, True, False]), [9.81, 2.0, 0.5])
    np.testing.assert_allclose(envs.xi, [[9.81, 2, 0.5], [10, 1, 1], [9.81, 2, 0.5], [10, 1, 1]], rtol=1e-6)
    envs.set_xi(np.array([3], np.int32), np.array([[1.0, 1.0, 1.0]]))  # float64 rows converted
    np.testing.assert_allclose(envs.xi[3], [1, 1, 1])


def test_written_xi_survives_autoresets_only_without_resampling():
    """reset() draws every env's ξ afresh; an autoreset keeps what set_xi wrote when the
    set does not resample."""
    for resample in (True, False):
        params = {"resample_on_reset": resample, "params": {"length": {"kind": "fixed", "value": 2}}}
        envs = paramix.VecEnv("dummy", 2, backend="cpu", params=params)
        envs.reset()
        envs.set_xi([0], [3.0, 2.0])
        for _ in range(2):
            _, r, _, tr, _ = envs.step(held(envs, [1.0 / 3]))
        assert tr.all()
        assert r[0] == pytest.approx(1.0)  # gain 3 during the episode
        assert envs.xi[0, 0] == (1.0 if resample else 3.0)
        envs.reset()
        assert envs.xi[0, 0] == 1.0


def test_a_grid_covers_the_plane_last_axis_fastest():
    r5, r6 = [1.0, 2.0, 4.0], [1.0, 8.0]
    envs = paramix.VecEnv("octorotor", 12, backend="cpu")
    envs.set_params({"grid": [{"param": "r5", "values": r5}, {"param": "r6", "values": r6}]})
    envs.reset()
    cols = [envs.param_names.index("r5"), envs.param_names.index("r6")]
    points = np.array(list(itertools.product(r5, r6)), np.float32)
    np.testing.assert_array_equal(envs.xi[:, cols], np.concatenate([points, points]))
    # the mapping form of a grid, with NumPy values
    envs.set_params({"grid": {"r5": np.array(r5), "r6": np.array(r6)}})
    envs.reset()
    np.testing.assert_array_equal(envs.xi[:, cols], np.concatenate([points, points]))
    assert envs.params["grid"] == [{"param": "r5", "values": r5}, {"param": "r6", "values": r6}]


def test_a_table_and_distributions(backend):
    envs = paramix.VecEnv("pendulum", 400, backend=backend)
    envs.set_params(
        {
            "params": {"g": {"kind": "uniform", "lo": 5.0, "hi": 15.0}},
            "table": {"columns": ["mass", "length"], "rows": [[1.0, 0.5], [2.0, 1.5]]},
        }
    )
    envs.reset(seed=1)
    xi = envs.xi
    assert (xi[:, 0] >= 5).all() and (xi[:, 0] <= 15).all()
    assert 9.0 < xi[:, 0].mean() < 11.0 and xi[:, 0].std() > 2.0
    np.testing.assert_array_equal(xi[0::2, 1:], np.tile([1.0, 0.5], (200, 1)))
    np.testing.assert_array_equal(xi[1::2, 1:], np.tile([2.0, 1.5], (200, 1)))


def test_set_params_from_a_toml_file_equals_the_mapping(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(
        'resample_on_reset = true\n[params]\nmass = { kind = "choice", values = [0.5, 2.0] }\n'
        '[[grid]]\nparam = "g"\nvalues = [5.0, 10.0]\n'
    )
    from_file = paramix.VecEnv("pendulum", 32, backend="cpu", params=path)
    from_dict = paramix.VecEnv(
        "pendulum",
        32,
        backend="cpu",
        params={"params": {"mass": {"kind": "choice", "values": [0.5, 2.0]}}, "grid": {"g": [5.0, 10.0]}},
    )
    from_file.reset(seed=3)
    from_dict.reset(seed=3)
    np.testing.assert_array_equal(from_file.xi, from_dict.xi)
    assert set(np.unique(from_file.xi[:, 1])) == {0.5, 2.0}
    np.testing.assert_array_equal(from_file.xi[:, 0], np.tile([5.0, 10.0], 16))
    late = paramix.VecEnv("pendulum", 32, backend="cpu")
    late.set_params(str(path))
    late.reset(seed=3)
    np.testing.assert_array_equal(late.xi, from_file.xi)


def test_set_params_applies_over_the_set_or_replaces_it():
    envs = paramix.VecEnv("pendulum", 2, backend="cpu", params={"params": {"g": {"kind": "fixed", "value": 3.0}}})
    envs.set_params({"params": {"mass": {"kind": "fixed", "value": 2.0}}})
    envs.reset()
    np.testing.assert_allclose(envs.xi[0], [3.0, 2.0, 1.0])
    envs.set_params({"params": {"length": {"kind": "fixed", "value": 0.5}}}, replace=True)
    envs.reset()
    np.testing.assert_allclose(envs.xi[0], [10.0, 1.0, 0.5])
    assert envs.params["params"]["length"] == {"kind": "fixed", "value": 0.5}


def test_new_params_take_effect_at_the_next_reset():
    envs = paramix.VecEnv("pendulum", 2, backend="cpu")
    envs.reset()
    envs.set_params({"params": {"g": {"kind": "fixed", "value": 4.0}}})
    assert envs.xi[0, 0] == 10.0
    envs.reset()
    assert envs.xi[0, 0] == 4.0
