"""The paper's published tables, as the package ships them (its resources' paper/),
are consistent with themselves and with the package's constants."""

import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax._resources import resource

TABLE_ROUNDING_PCT = 1.0  # whole percent, rounded or truncated: psi2's 90.72 % is printed as 90


def _read(name):
    lines = [ln for ln in resource("paper", name).read_text().splitlines() if not ln.startswith("#")]
    header = lines[0].split(",")
    return header, [ln.split(",") for ln in lines[1:]]


def test_table2_reductions_follow_from_its_amplitudes():
    header, rows = _read("paper_table2_amplitudes.csv")
    assert header == ["angle", "without_control [deg]", "with_mtaps [deg]", "reduction [%]"]
    a = np.array([[float(x) for x in r[1:]] for r in rows])
    red = 100 * (1 - a[:, 1] / a[:, 0])
    np.testing.assert_allclose(red, a[:, 2], atol=TABLE_ROUNDING_PCT)
    # The paper's averages (89.5 % ASPD, 90 % SBP, 89.7 % overall) are those of its
    # printed whole percentages; from the amplitudes they are 89.6, 90.4 and 90.0 %.
    printed = a[:, 2]
    assert printed[:2].mean() == pytest.approx(89.5) and printed[2:].mean() == pytest.approx(90.0)
    assert printed.mean() == pytest.approx(89.75)
    assert red.mean() == pytest.approx(90.0, abs=0.05)


def test_table1_matches_the_safety_inputs():
    _, rows = _read("paper_table1_operator.csv")
    t = {r[0]: float(r[1]) for r in rows}
    T = m.TABLE1
    assert (t["body_mass"], t["friction_coefficient"], t["gravitational_acceleration"]) == (T["mass"], T["mu"], T["g"])
    assert (t["backward_inclination"], t["pull_above_horizontal"]) == (T["lean_deg"], T["pull_deg"])
    assert (t["feet_to_centre_of_mass"], t["feet_to_hands"], t["safety_factor"]) == (T["L"], T["H"], T["safety_factor"])
