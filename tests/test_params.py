"""Parameters: names, units, overrides and the accepted ranges."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m


def test_every_named_parameter_round_trips(prototype):
    table = m.param_table(prototype)
    assert set(table) == set(m.PARAMETERS)
    for name, row in table.items():
        q = m.set_param(prototype, name, row["value"] * 1.1 + 0.01 if m.PARAMETERS[name].kind != "flag" else 1.0)
        assert m.param_table(q)[name]["value"] != row["value"] or m.PARAMETERS[name].kind == "flag"


def test_the_clamp_is_switched_by_name(prototype):
    """`rigid_clamp` is the static flag, not a leaf: 0 or 1, one value for a run or batch."""
    joint = m.set_param(prototype, "rigid_clamp", 0)
    assert prototype.rigid_clamp and not joint.rigid_clamp and m.set_param(joint, "rigid_clamp", 1.0).rigid_clamp
    for bad in (0.5, 2, jnp.array([0.0, 1.0])):
        with pytest.raises(m.ParameterError, match="rigid_clamp must be 0"):
            m.set_param(prototype, "rigid_clamp", bad)
    with pytest.raises(m.ParameterError, match="and rigid_clamp"):  # named beside the parameters
        m.set_param(prototype, "rigid", 0)
    from mtaps_jax.analysis.files import changed_parameters

    assert changed_parameters(joint, prototype) == {"rigid_clamp": {"value": 0, "preset": 1, "unit": "1"}}


def test_angles_are_degrees_at_the_edges(prototype):
    assert m.param_table(prototype)["beta1"]["value"] == pytest.approx(20.0)
    assert m.param_table(prototype)["beta1"]["unit"] == "deg"
    q = m.set_param(prototype, "theta2y", 45.0)
    assert float(q.crane.luff) == pytest.approx(math.radians(45.0))


def test_band_defaults(prototype):
    lo, hi = prototype.taglines.band
    m2g = float(prototype.bodies.m2 * prototype.g)
    np.testing.assert_allclose(lo, 0.05 * m2g)
    np.testing.assert_allclose(hi, 0.45 * m2g)
    q = m.set_param(prototype, "F_s", 30.0)
    np.testing.assert_allclose(q.taglines.pretension, 30.0)


@pytest.mark.parametrize(
    "name,value,match",
    [
        ("m1", 0.0, "m1 = 0 kg is out of range; it must be > 0"),
        ("m2", -3.0, "m2"),
        ("L1", -1.0, "L1"),
        ("sbp_length", 0.0, "sbp_length"),
        ("joint_stiffness", -1.0, "joint_stiffness .* >= 0"),
        ("K", -5.0, "K"),
        ("feedforward", 0.5, "0 or 1"),
        ("L2", 5.0, "L2 exceeds sbp_length"),
        ("delta_N", 1e3, "band of line N is inverted"),
        ("g", float("nan"), "not finite"),
        ("B", float("inf"), "not finite"),
    ],
)
def test_bad_values_are_named(prototype, name, value, match):
    with pytest.raises(m.ParameterError, match=match):
        m.check_params(m.set_param(prototype, name, value))


def test_unknown_names():
    with pytest.raises(m.ParameterError, match="unknown parameter 'mass'"):
        m.set_param(m.preset(), "mass", 1.0)
    for kind, kwargs in [("preset", dict(name="huge")), ("sea", dict(sea="ss9")), ("control", dict(control="pid"))]:
        with pytest.raises(m.ParameterError, match=f"unknown {kind}"):
            m.preset(**kwargs)


def test_presets_hold_the_paper_values():
    f = m.param_table(m.preset("full-scale"))
    for k, v in dict(L_EF=4, L_HM=2, L_MN=2, L_OH=8, L_OD=7.6, L_OE=8.4, beta1=20, beta2=20, L1=2, sbp_length=5, m2=600).items():
        assert f[k]["value"] == pytest.approx(v), k
    p = m.param_table(m.preset("prototype"))
    for k, v in dict(L_EF=1.0, m1=5, m2=10, L1=1.2).items():
        assert p[k]["value"] == pytest.approx(v), k
    assert p["L_HM"]["value"] + p["L_MN"]["value"] == pytest.approx(1.0)


def test_sea_presets():
    s = m.sea_state("stewart-table2")
    x, _, _ = s.motion(jnp.asarray(2.5))  # quarter period of roll: 6 sin(pi/2) = 6 deg
    assert math.degrees(float(x[0])) == pytest.approx(6.0)
    assert math.degrees(float(x[1])) == pytest.approx(4 * math.sin(math.pi * 2.5 / 6))
    s = m.sea_state("ss4")
    assert math.degrees(float(s.amplitude[0, 0])) == pytest.approx(6.8)
    assert float(s.period[1, 0]) == pytest.approx(7.0)


def test_uniform_beam_stays_uniform(prototype):
    q = m.set_param(prototype, "sbp_length", 2.0)
    assert float(q.bodies.L2) == pytest.approx(1.0)
    r = m.set_param(m.set_param(prototype, "L2", 0.4), "sbp_length", 2.0)  # off-end clamp kept
    assert float(r.bodies.L2) == pytest.approx(0.4)
    assert float(r.bodies.tip_distance) == pytest.approx(1.4)


def test_set_param_keeps_a_batch(prototype):
    import jax

    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), prototype, prototype)
    assert m.set_param(batch, "K", 5.0).taglines.K.shape == (2,)
    assert m.set_param(batch, "Lz", 1.0).crane.base_offset.shape == (2, 3)


def test_set_params_sets_each_in_its_order(prototype):
    """`set_params` is `set_param` over its items in their order: a mapping and pairs
    give the same parameters, and where two items touch one leaf the later wins."""
    import jax

    q = m.set_params(prototype, {"K": 5.0, "beta1": 12.0, "winch_tau": 0.1})
    r = m.set_param(m.set_param(m.set_param(prototype, "K", 5.0), "beta1", 12.0), "winch_tau", 0.1)
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(lambda a, b: bool(jnp.array_equal(a, b)), q, r))
    assert q.winch_lag and float(m.PARAMETERS["beta1"].to_edge(float(m.PARAMETERS["beta1"].get(q)))) == pytest.approx(12.0)
    assert float(m.set_params(prototype, [("K", 5.0), ("K", 7.0)]).taglines.K) == 7.0
    uniform = m.set_params(prototype, [("sbp_length", 2.0), ("B", 3.0)])  # L2 follows the uniform beam's length
    assert float(uniform.bodies.L2) == pytest.approx(1.0)
    assert m.set_params(prototype, {}) is prototype
