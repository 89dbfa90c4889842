"""The prototype preset against the paper's Table 2, and the Table 2 fit that its
fitted defaults come from (docs/presets.md, docs/identification.md)."""

import json
import math

import notebooks as nbrun
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.paper.table2 import TABLE2_SIGMA_DEG, paper_table2, table2_amplitudes

TABLE2_MATCH_DEG = TABLE2_SIGMA_DEG  # each published amplitude's stated uncertainty
PRESET_ROUNDING_SE = 0.05  # the preset rounds each fitted value to 2 or 3 digits
FIT_COST_MAX = 1.2  # the rigid clamp's floor is 1.125 (the paper's theta2 differs from theta1)


def test_prototype_reproduces_table2():
    """The preset as shipped (the rigid clamp, exact law) gives all eight amplitudes of
    Table 2 within the stated sigma."""
    p = m.preset("prototype", "stewart-table2", "mtaps")
    assert p.rigid_clamp
    amp = np.asarray(table2_amplitudes(p))
    paper = paper_table2()
    target = np.stack([paper["none"], paper["mtaps"]])
    assert np.all(np.isfinite(amp))
    np.testing.assert_array_less(np.abs(amp - target), TABLE2_MATCH_DEG)


COMMITTED_FIT = m.resource("identified", "prototype-table2.json")
"""`mtaps identify --table2 --out mtaps_jax/resources/identified/prototype-table2.json`: the default
fit with its stiffness profile, which `mtaps reproduce` reads."""
COMMITTED_FIT_SE = 1e-3
"""The committed fit and a fresh one agree to this share of a standard error: the same
code on the same data, up to the optimiser's stopping point (`TABLE2_FTOL`)."""


@pytest.fixture(scope="module")
def table2_fit():
    """The default Table 2 fit (rigid clamp; K and the axes free) from the values
    before the fit: K 2000 and both axes through the reference point. Its stiffness
    profile is checked on the committed fit (the profile's code runs in the Table 2
    notebook's test, with short settings)."""
    return m.fit_table2(start={"K": 2000.0, "roll_axis_z": 0.0, "pitch_axis_z": 0.0}, profile=False, progress=None)


def test_table2_fit_gives_the_preset(table2_fit):
    r = table2_fit
    p = m.preset("prototype")
    assert r["optimizer"]["converged"]
    assert r["cost"] < FIT_COST_MAX
    assert r["optimizer"]["history"][0]["cost"] > 10 * r["cost"]  # it did move
    for name, e in r["estimates"].items():
        preset_value = float(m.PARAMETERS[name].get(p))
        assert e["status"] != "unidentifiable"
        assert abs(e["value"] - preset_value) < PRESET_ROUNDING_SE * e["se"], name


def test_the_committed_table2_fit_is_current(table2_fit):
    committed = json.loads(COMMITTED_FIT.read_text())
    assert committed["free"] == table2_fit["free"] and committed["clamp"] == table2_fit["clamp"]
    for name, e in table2_fit["estimates"].items():
        assert abs(committed["estimates"][name]["value"] - e["value"]) < COMMITTED_FIT_SE * e["se"], name


def test_table2_profile_bounds_the_joint_from_below():
    prof = json.loads(COMMITTED_FIT.read_text())["stiffness_profile"]
    assert all(prof["converged"]) and prof["bound_note"] is None
    delta = np.asarray(prof["delta_cost"], dtype=float)
    assert np.all(np.diff(delta) < 0)  # the stiffer the joint, the closer to the clamp's fit
    bound = prof["joint_stiffness_lower_bound_95"]
    assert bound is not None and prof["joint_stiffness"][0] < bound < prof["joint_stiffness"][-1]
    assert float(m.preset("prototype").bodies.joint_stiffness) > bound  # the joint of rigid_clamp=0


@pytest.mark.parametrize(
    "delta, bound, note",
    [
        ([9.0, 5.0, 1.0, 0.2], 2.0 * 2.0 ** ((5.0 - 3.84) / 4.0), None),  # crossing between 2 and 4
        ([3.0, 2.0, 1.0, 0.2], None, "the bound is lower"),
        ([9.0, 8.0, 7.0, 5.0], None, "the bound is higher"),
        ([9.0, float("nan"), 1.0, 0.2], None, "a solve failed at 2"),
        ([9.0, 1.0, 5.0, 0.2], None, "more than once"),
    ],
)
def test_lower_bound_interpolates_or_says_why(delta, bound, note):
    from mtaps_jax.paper.table2 import lower_bound

    got, why = lower_bound([1.0, 2.0, 4.0, 8.0], delta)
    if bound is None:
        assert got is None and note in why
    else:
        assert why is None and got == pytest.approx(bound, rel=1e-12)


def test_table2_notebook(tmp_path, monkeypatch):
    nb, out = nbrun.execute("02_table2.ipynb", tmp_path, monkeypatch,
                            "{'result': result, 'steps': MAX_STEPS, 'duration': DURATION}")
    r = out["result"]
    assert r["duration_s"] == out["duration"] == float(nbrun.setting("02_table2.ipynb", "MTAPS_NB_TABLE2_DURATION"))
    assert r["optimizer"]["steps"] <= out["steps"]
    free = ["K", "roll_axis_z", "pitch_axis_z"]
    assert list(r["estimates"]) == free and r["clamp"] == "rigid"
    assert all(math.isfinite(e["value"]) for e in r["estimates"].values())
    angles = {"theta1", "psi1", "theta2", "psi2"}
    for kind in ("paper", "start", "fitted"):
        assert set(r["amplitudes_deg"][kind]) == {"none", "mtaps"}
        assert all(set(r["amplitudes_deg"][kind][c]) == angles for c in ("none", "mtaps"))
    assert r["cost"] <= r["optimizer"]["history"][0]["cost"]  # the optimiser never goes uphill
    assert len(r["jacobian"]["singular_values"]) == len(free)
    text = nbrun.text(nb)
    for heading in ("reduction (%)", "95 % interval", "ranked by total influence", "singular values",
                    "95 % lower bound on the joint stiffness"):
        assert heading in text, heading
    assert nbrun.images(nb) >= 1  # the correlation figure
