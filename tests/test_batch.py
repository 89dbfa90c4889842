"""Batch evaluation: the grid, metrics inside the compiled call, sharding."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.analysis import batch as _batch
from mtaps_jax.analysis import metrics as _metrics
from mtaps_jax.cli import main

SHARDED_RTOL = 1e-12  # the required bound, relative to max(1, |value|): the same per-element
# program on each device, vectorised over another number of lanes (measured 7e-14 of a 41 N peak)
ENGINE_RTOL = 1e-4  # relative to max(1, |value|): the engines compile the same solve apart, and a
# rounding-level difference moves an accept/reject decision of the adaptive steps, so they agree to
# the solver's tolerance, not to rounding (rtol 1e-6: measured 1.2e-5 of a 41 N peak tension)


def test_grid_labels_and_metrics_match_single_runs(prototype):
    batch, rows = _batch.grid(prototype, seas=("ss3",), controls=("mtaps", "hmclm"), masses=(10.0, 14.0), K=(1000.0, 2500.0))
    assert len(rows) == 2 * (1 + 2 * 2)  # per mass: a none run, then 2 controls x 2 gains
    assert [r["control"] for r in rows[:5]] == ["none", "mtaps", "mtaps", "hmclm", "hmclm"]
    ts = m.save_times(8.0, 10.0)
    out = _batch.evaluate_batch(batch, ts)
    for i in (0, 3, 7):
        p = __import__("jax").tree_util.tree_map(lambda x: x[i], batch)
        tr = m.simulate(p, ts)
        # smooth=False: batched and single runs agree to the solver's accuracy (see test_simulate)
        np.testing.assert_allclose(out["amplitude_deg"][i], _metrics.amplitude_deg(tr.q), atol=1e-3)
    # the band scales with the payload's mass
    heavy = __import__("jax").tree_util.tree_map(lambda x: x[5], batch)
    assert float(heavy.bodies.m2) == 14.0
    np.testing.assert_allclose(heavy.taglines.band[1], 0.45 * 14.0 * float(heavy.g))
    with pytest.raises(m.ParameterError, match="unknown gain"):
        _batch.grid(prototype, Kp=(1.0,))


def test_batch_eval_command(capsys, tmp_path):
    out = tmp_path / "grid"
    code = main(["batch-eval", "--sea", "ss3,stewart-table2", "--control", "mtaps,hmclm", "--K", "1500,2500",
                 "--duration", "6", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"mtaps: wrote {out}.csv, {out}.json\n" in err  # what it wrote
    doc = json.loads((tmp_path / "grid.json").read_text())
    runs = doc["runs"]
    assert len(runs) == 2 * (1 + 2 * 2)
    for r in runs:
        assert all(np.isfinite(r[f"amplitude_{a}_deg"]) for a in ("theta1", "psi1", "theta2", "psi2"))
        if r["control"] != "none":
            assert np.isfinite(r["reduction_mean_pct"])
    header = (tmp_path / "grid.csv").read_text().splitlines()[0]
    assert header.startswith("sea,m2,control,K,amplitude_theta1_deg")
    assert main(["batch-eval", "--sea", "ss3", "--duration", "6", "--out", str(out)]) == 2  # no --force
    assert "exists" in capsys.readouterr().err


@pytest.mark.slow
def test_sharded_equals_single_device(tmp_path):
    """Four forced CPU devices (in a subprocess: the flag must precede JAX's start):
    the default engine there (independent solves, `lax.map` in a `shard_map`, the 14
    runs padded to 16) against one device, and against the vmapped engine."""
    script = textwrap.dedent(
        """
        import json, sys
        import numpy as np
        import jax
        jax.config.update("jax_enable_x64", True)
        import mtaps_jax as m
        from mtaps_jax.analysis import batch as _batch
        assert len(jax.devices()) == 4, jax.devices()
        p = m.preset("prototype", "ss3", "mtaps")
        batch, rows = _batch.grid(p, seas=("ss3", "ss4"), controls=("mtaps", "hmclm"), K=(1000.0, 2000.0, 3000.0))
        ts = m.save_times(6.0, 10.0)
        sharded = _batch.evaluate_batch(batch, ts)
        single = _batch.evaluate_batch(batch, ts, mesh=_batch.batch_mesh(jax.devices()[:1]))
        def gap(a, b):  # booleans must match; so must NaN (never settles) and inf (lines detached)
            a, b = np.asarray(a, float), np.asarray(b, float)
            if not np.array_equal(np.isfinite(a), np.isfinite(b)) or not np.array_equal(
                    a[~np.isfinite(a)], b[~np.isfinite(b)], equal_nan=True):
                return float("inf")
            f = np.isfinite(a)
            return float(np.max(np.abs(a - b)[f] / np.maximum(1.0, np.abs(b[f])), initial=0.0))
        vmapped = _batch.evaluate_batch(batch, ts, engine="vmap")
        worst = max(gap(sharded[k], single[k]) for k in sharded)
        engines = max(gap(sharded[k], vmapped[k]) for k in sharded)
        print(json.dumps({"n": len(rows), "worst": worst, "engines": engines}))
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["n"] == 2 * (1 + 2 * 3)  # 14 runs: padded to 16 over 4 devices
    assert res["worst"] <= SHARDED_RTOL
    assert res["engines"] <= ENGINE_RTOL


def test_chunked_map_is_vmap_in_the_members_order():
    import jax
    import jax.numpy as jnp

    def f(a):
        x, y = a
        return {"s": jnp.sin(x) * y[0], "v": y * x}

    for n, chunk in ((10, 4), (12, 4), (3, 4), (7, 7)):
        xs = (jnp.linspace(0.1, 1.0, n), jnp.arange(2.0 * n).reshape(n, 2))
        got, want = _batch.chunked_map(f, xs, chunk), jax.vmap(f)(xs)
        for k in want:
            assert got[k].shape == want[k].shape
            np.testing.assert_array_equal(got[k], want[k])


def test_spread_leaves_a_single_device_alone():
    import jax.numpy as jnp

    tree = {"a": jnp.ones((4, 2)), "b": jnp.zeros(4)}
    assert _batch.spread(tree) is tree  # one device here (the tuner's two-device test shards)


FLOAT32_AMPLITUDE_TOL_DEG = 0.01  # measured 0.001 deg worst over 256 varied 60 s runs
FLOAT32_TENSION_TOL_N = 0.1  # measured 0.008 N


def test_float32_batch_agrees_with_float64(prototype):
    import jax.numpy as jnp

    batch, _ = _batch.grid(prototype, seas=("ss3", "stewart-table2"), controls=("mtaps", "hmclm"), K=(1500.0, 2500.0))
    ts = m.save_times(20.0, 10.0)
    a = _batch.evaluate_batch(batch, ts)
    b = _batch.evaluate_batch(batch, ts, dtype=jnp.float32)
    assert b["amplitude_deg"].dtype == np.float32
    np.testing.assert_allclose(b["amplitude_deg"], a["amplitude_deg"], atol=FLOAT32_AMPLITUDE_TOL_DEG)
    np.testing.assert_allclose(b["peak_tension_N"], a["peak_tension_N"], atol=FLOAT32_TENSION_TOL_N)


def test_a_reduction_is_not_applicable_where_the_uncontrolled_run_does_not_sway():
    """Waves from the beam drive no theta: its reduction is not applicable (None: an
    empty cell in the CSV), the mean is over the angles that sway, and nothing divides
    by zero (no RuntimeWarning), per run and over a seed ensemble."""
    import warnings

    red, mean = _metrics.reduction_pct(np.array([0.1, 0.2, 0.1, 0.2]), np.array([0.0, 1.0, 0.0, 1.0]))
    assert np.isnan(red[0]) and float(red[1]) == pytest.approx(80.0) and float(mean) == pytest.approx(80.0)
    assert np.isnan(_metrics.reduction_pct(np.ones(4), np.zeros(4))[1])  # a calm sea: no mean either
    n = 4  # two seeds, none and mtaps
    rows = [{"sea": f"pm:seed={k}", "m2": 10.0, "control": c} for k in (0, 1) for c in ("none", "mtaps")]
    sway = np.array([[0.0, 2.0, 0.0, 2.0], [0.0, 0.1, 0.0, 0.1], [0.0, 2.4, 0.0, 2.4], [0.0, 0.12, 0.0, 0.12]])
    metrics = {"amplitude_deg": sway, "rms_deg": sway / 2, "most_probable_max_deg": sway * 2,
               "peak_tension_N": np.zeros((n, 4)), "peak_operator_force_N": np.zeros((n, 2)),
               **{k: np.zeros(n) for k in ("saturation_tension_pct", "saturation_operator_pct", "settling_time_s",
                                          "num_steps", "static_cable_tension_N", "min_cable_tension_N",
                                          "min_cable_tension_ratio", "slack", "slack_pct", "max_abs_psi_deg")},
               "min_line_cosine": np.ones((n, 4)), "valid": np.ones(n, dtype=bool)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        records = _batch.table(rows, metrics)
        (ens,) = [e for e in _batch.ensembles(records, {r["sea"]: "pm" for r in rows}) if e["control"] == "mtaps"]
    run = records[1]
    assert run["reduction_theta1_pct"] is None and run["reduction_psi1_pct"] == pytest.approx(95.0)
    assert run["reduction_mean_pct"] == pytest.approx(95.0) and run["reduction_significant_mean_pct"] == pytest.approx(95.0)
    assert ens["reduction_theta1_pct"] is None and ens["reduction_mean_pct"] == pytest.approx(95.0)
