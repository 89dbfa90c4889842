"""A wave scatter diagram (`sea.scatter`): DNV-RP-C205's Tz / Tp relation, the file's
reading and its refusals, the Froude scaling, and the workability over a chart's
limits against shares worked by hand."""

import numpy as np
import pytest

from mtaps_jax._errors import ParameterError
from mtaps_jax.sea import scatter as SC

TZ_OVER_TP_TOL = 1e-4
"""The relation's values as DNV-RP-C205 tabulates them, to their four digits."""


def _write(tmp_path, text, name="s.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_tz_over_tp_is_dnv_s_relation():
    assert SC.tz_over_tp(1.0) == pytest.approx(0.7118, abs=TZ_OVER_TP_TOL)  # Pierson-Moskowitz
    assert SC.tz_over_tp(3.3) == pytest.approx(0.7777, abs=TZ_OVER_TP_TOL)
    assert SC.tp_of_tz(7.777, 3.3) == pytest.approx(10.0, rel=1e-3)


def test_a_scatter_reads_normalised_and_its_tz_converted(tmp_path):
    s = SC.read_scatter(_write(tmp_path, "hs_m,tp=6,tp=8,tp=10\n1,10,20,10\n2,5,30,15\n3,0,5,5\n"))
    assert s.period == "tp" and s.tp.tolist() == [6.0, 8.0, 10.0] and s.hs_upper.tolist() == [1.0, 2.0, 3.0]
    assert s.probability.sum() == pytest.approx(1.0) and s.probability[1, 1] == pytest.approx(0.3)
    z = SC.read_scatter(_write(tmp_path, "hs_m,tz=5,tz=7\n1,1,1\n", "z.csv"), gamma=1.0)
    assert z.period == "tz" and z.tp == pytest.approx(np.array([5.0, 7.0]) / SC.tz_over_tp(1.0))
    half = SC.froude(s, 4.0)
    assert half.hs_upper.tolist() == [0.25, 0.5, 0.75] and half.tp.tolist() == [3.0, 4.0, 5.0]


def test_workability_is_the_share_within_the_limit_at_each_period(tmp_path):
    """Limits 1.5, 2.5 and 2.5 m at 6, 8, 10 s: at 6 s the 1 m bin (0.10), at 8 s the 1 and
    2 m bins (0.20 + 0.30), at 10 s likewise (0.10 + 0.15): 0.85; a bin at 12 s lies
    outside the chart, uncovered and not workable."""
    s = SC.read_scatter(_write(tmp_path, "hs_m,tp=6,tp=8,tp=10\n1,10,20,10\n2,5,30,15\n3,0,5,5\n"))
    share, uncovered = SC.workability(s, [6.0, 8.0, 10.0], [1.5, 2.5, 2.5])
    assert share == pytest.approx(0.85) and uncovered == 0.0
    assert SC.workability(s, [6.0, 8.0, 10.0], [0.5, 0.5, 0.5]) == (0.0, 0.0)
    assert SC.workability(s, [6.0, 10.0], [1.5, 3.5])[0] == pytest.approx(0.10 + 0.20 + 0.30 + 0.10 + 0.15 + 0.05)
    wide = SC.read_scatter(_write(tmp_path, "hs_m,tp=8,tp=12\n1,50,50\n", "w.csv"))
    assert SC.workability(wide, [6.0, 8.0, 10.0], [2.0, 2.0, 2.0]) == (pytest.approx(0.5), pytest.approx(0.5))


@pytest.mark.parametrize("text, match", [
    ("hs,tp=6\n1,1\n", "must start with hs_m"),
    ("hs_m,tp=6,tz=8\n1,1,1\n", "must all be tp=S"),
    ("hs_m,6\n1,1\n", "must all be tp=S"),
    ("hs_m,tp=8,tp=6\n1,1,1\n", "must be positive and increase"),
    ("hs_m,tp=6\n2,1\n1,1\n", "upper edges must be positive and increase"),
    ("hs_m,tp=6,tp=8\n1,1\n", "row 2 has 2 values, the header 3"),
    ("hs_m,tp=6\n1,-1\n", "negative"),
    ("hs_m,tp=6\n1,0\n", "sum to 0"),
    ("hs_m,tp=6\n1,x\n", "is not a number"),
    ("hs_m,tp=6\n", "at least one row"),
])
def test_a_bad_scatter_is_refused_naming_what_to_fix(tmp_path, text, match):
    with pytest.raises(ParameterError, match=match):
        SC.read_scatter(_write(tmp_path, text))
    with pytest.raises(ParameterError, match="no such file"):
        SC.read_scatter(tmp_path / "none.csv")
