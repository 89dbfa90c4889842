"""The readers of what users write: a tune configuration's schema (`commands.tune.CONFIG`,
`_schema.check_table`) and strict numbers (`_schema.number`). Properties: whatever value
a configuration holds at whatever key, reading it ends in the problem or in a
`ParameterError` naming the key, never in another exception; a number is read as
Python reads it or refused, never read as another number."""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mtaps_jax._errors import ParameterError
from mtaps_jax._schema import Table, check, number
from mtaps_jax.commands import parse
from mtaps_jax.commands.tune import CONFIG, check_problem, problem_from, schedule_grid

ARGS = parse(["tune", "--out", "g"])

scalars = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=12))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                      st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=12)


def _paths(table: Table, prefix=()):
    for key, hint in table.fields.items():
        yield prefix + (key,)
        if isinstance(hint, Table):
            yield from _paths(hint, prefix + (key,))


PATHS = list(_paths(CONFIG))


def _doc_with(path, value) -> dict:
    doc: dict = {}
    node = doc
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = value
    return doc


def _read(doc):
    from mtaps_jax._schema import check_table

    check_table(doc, CONFIG, "--config c.toml:")
    problem, seas, controls, masses, _ = problem_from(doc, ARGS)
    grid = schedule_grid(doc, ARGS, problem)
    if grid is not None:  # a [schedule]'s cells are the tune's seas
        seas = [grid.spec(*node) for node in grid.nodes()]
    check_problem(problem, seas, controls, masses)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(PATHS), value=values)
def test_any_value_at_any_key_is_read_or_refused_by_name(path, value):
    doc = _doc_with(path, value)
    try:
        _read(doc)
    except ParameterError as err:
        text = str(err).replace("-", "_").lower()
        # named by its key, or by what it holds (a sea, a control, a parameter's name)
        assert any(part.lower().rstrip("s") in text for part in path), (path, str(err))


SCHEDULE = {"limits": {"exceedance_probability": 0.01},
            "schedule": {"hs": [1.5, 3.0], "tp": [8.0, 10.0], "heading": [90.0, 120.0]}}
"""A valid [schedule] configuration (`tuning.schedule.SeaGrid`)."""


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(field=st.sampled_from(["hs", "tp", "heading", "gamma"]),
       value=st.one_of(values, st.lists(st.floats(-1e3, 1e3), max_size=4)))
def test_any_schedule_value_is_read_or_refused_by_name(field, value):
    """A [schedule] field of any value or list of numbers: a grid, or an error naming
    the schedule (or the sea a cell would be)."""
    doc = {**SCHEDULE, "schedule": {**SCHEDULE["schedule"], field: value}}
    try:
        _read(doc)
    except ParameterError as err:
        text = str(err).lower()
        assert "schedule" in text or field in text, str(err)


@settings(max_examples=60, deadline=None)
@given(key=st.text(min_size=1, max_size=10).filter(lambda k: k not in CONFIG.fields), value=values)
def test_an_unknown_key_is_named(key, value):
    with pytest.raises(ParameterError, match="unknown key"):
        _read({key: value})


@pytest.mark.parametrize("doc, match", [
    ({"search": {"span": 5.0}}, r"search.span = 5.0 must be a list of 2 numbers"),
    ({"weights": {"angles": [1, 2, 3]}}, r"weights.angles = \[1, 2, 3\] must be a list of 4 numbers"),
    ({"masses": [600, "heavy"]}, r"masses\[1\] = 'heavy' must be a number"),
    ({"spread": {"m2": True}}, r"spread.m2 = True must be a number"),
    ({"targets": {"worst_reduction_pct": float("nan")}}, r"targets.worst_reduction_pct = nan is not finite"),
    ({"search": {"screen": 2.0}}, r"search.screen = 2.0 must be an integer"),
])
def test_the_schema_names_the_key_and_the_shape(doc, match):
    with pytest.raises(ParameterError, match=match):
        _read(doc)


def test_check_takes_optional_and_nested_types():
    check(3, float | None, "x")
    check([1.0, 2], tuple[float, float], "x")
    check({"a": 1.5}, dict[str, float], "x")
    for value, hint in ((None, float), ("3", float), ([1.0], tuple[float, float]), ({"a": "b"}, dict[str, float]),
                        (1.5, int), (True, int), (1, bool)):
        with pytest.raises(ParameterError, match="x"):
            check(value, hint, "x")


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_a_number_reads_as_python_writes_it(x):
    assert number(repr(x)) == x
    assert number(f"{x:e}") == float(f"{x:e}")


@given(st.text(max_size=10))
def test_a_number_is_python_s_or_refused_never_another(text):
    try:
        v = number(text, "v", finite=False)
    except ParameterError as err:
        assert "v = " in str(err)
        return
    assert v == float(text) or (math.isnan(v) and math.isnan(float(text)))
    assert "_" not in text and "," not in text


@pytest.mark.parametrize("text, match", [
    ("1_9", r"write the number without '_' \(e.g. 19\)"),
    ("1,5", r"use a point for the decimals \(e.g. 1.5\)"),
    ("inf", "is not finite"),
    ("nan", "is not finite"),
    ("one", "is not a number"),
    ("", "is not a number"),
])
def test_odd_spellings_are_refused_with_the_fix(text, match):
    with pytest.raises(ParameterError, match=match):
        number(text, "Hs")


def test_quick_replaces_the_sizes_and_the_command_line_still_wins():
    from mtaps_jax.commands.tune import QUICK

    problem = problem_from({"phases": 16, "search": {"screen": 256, "learning_rate": 0.5}},
                           parse(["tune", "--quick", "--out", "g"]))[0]
    assert (problem.phases, problem.draws, problem.verify_members) == (QUICK["phases"], QUICK["draws"],
                                                                       QUICK["verify_members"])
    assert problem.search.screen == QUICK["search"]["screen"] and problem.search.backoff == 0
    assert problem.search.learning_rate == 0.5  # a setting --quick does not size stays the file's
    assert problem_from({}, parse(["tune", "--quick", "--phases", "6", "--out", "g"]))[0].phases == 6


def test_sea_narrows_a_packaged_configuration_whose_targets_name_its_other_seas():
    from mtaps_jax.commands.tune import read_config

    doc = read_config("full-scale")  # its targets name ss3 and ss4
    _, seas, _, _, targets = problem_from(doc, parse(["tune", "--config", "full-scale", "--sea", "ss3", "--out", "g"]))
    assert seas == ["ss3"] and set(targets["nominal_reduction_pct"]) == {"ss3", "ss4"}
    with pytest.raises(ParameterError, match="'ss9' is not one of this tune's seas"):
        problem_from({**doc, "targets": {"nominal_reduction_pct": {"ss9": 90.0}}},
                     parse(["tune", "--sea", "ss3", "--out", "g"]))
