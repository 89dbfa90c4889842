"""One test per command-line guard (docs/reliability.md), and property tests of the
parsers, the record reader and the parameter validators: whatever they are given, they
answer or raise `ParameterError`, nothing else. Hypothesis runs few examples by
default; MTAPS_HYPOTHESIS_EXAMPLES=N runs N."""

import json
import math
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mtaps_jax._errors import FitError, ParameterError, SolveError, TuneError
from mtaps_jax.analysis import files as _io
from mtaps_jax.cli import main
from mtaps_jax.commands import COMMANDS, build_parser
from mtaps_jax.commands._common import (
    check_conflicts,
    check_initial,
    parse_assignments,
    parse_initial_deg,
    parse_list,
)
from mtaps_jax.commands._outputs import Output, check_outputs, out_prefix, sidecar
from mtaps_jax.model.control import SAFETY_PLAUSIBLE, TABLE1, safety, safety_warnings
from mtaps_jax.model.params import (
    PARAMETERS,
    SATURATING_SWAY_DEG,
    TIME_CONSTANT_PERIODS,
    WEAKEST_SWAY_DEG,
    check_params,
    pendulum_period,
    plausibility_warnings,
    plausible_range,
    set_param,
)
from mtaps_jax.model.presets import CONTROLS, PRESETS, preset, with_payload_mass
from mtaps_jax.sea.records import check_metadata, read_record

EXAMPLES = int(os.environ.get("MTAPS_HYPOTHESIS_EXAMPLES", "30"))
"""Examples per property: 30 keeps the file near a second in CI; raise it to search."""
PROPERTY = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
PROTOTYPE = preset("prototype")


def _args(**kw):
    import argparse

    base = {"set": None, "K": None, "B": None, "Ki": None, "Ko": None, "paper_safe_force": False, "m2": None}
    return argparse.Namespace(**{**base, **kw})


# --- outputs ---


def test_outputs_checked_before_the_run(tmp_path):
    csv = tmp_path / "run.png"
    with pytest.raises(ParameterError, match="the same file as --csv"):
        check_outputs([Output("--csv", csv), Output("--csv (sidecar)", sidecar(csv)),
                       Output("--plot", csv, image=True)], force=True)
    with pytest.raises(ParameterError, match=r"the same file as --csv \(sidecar\)"):
        check_outputs([Output("--csv (sidecar)", sidecar(csv)), Output("--out", sidecar(csv))], force=True)
    csv = tmp_path / "run.csv"
    with pytest.raises(ParameterError, match="a plot is a PNG"):
        check_outputs([Output("--plot", tmp_path / "run.csv.json", image=True)], force=True)
    with pytest.raises(ParameterError, match="does not exist"):
        check_outputs([Output("--csv", tmp_path / "no" / "run.csv")], force=False)
    with pytest.raises(ParameterError, match="is a folder"):
        check_outputs([Output("--csv", tmp_path)], force=True)
    with pytest.raises(ParameterError, match="not writable"):
        check_outputs([Output("--csv", Path("/proc/mtaps-run.csv"))], force=False)
    check_outputs([Output("--csv", csv), Output("--csv (sidecar)", sidecar(csv)),
                   Output("--plot", tmp_path / "run.png", image=True)], force=False)


def test_out_is_a_prefix():
    assert out_prefix("grid.csv", "--out", (".csv", ".json")) == "grid"
    assert out_prefix("grid.json", "--out", (".csv", ".json")) == "grid"
    assert out_prefix("res/grid", "--out", (".csv", ".json")) == "res/grid"
    with pytest.raises(ParameterError, match="cannot share standard output"):
        out_prefix("-", "--out", (".csv", ".json"))


def test_a_record_is_never_left_without_its_sidecar(tmp_path, monkeypatch):
    """Interrupted between the CSV and its sidecar, the new CSV goes too."""
    real = _io.atomic_write
    calls = []

    def interrupted(path, data, force=False):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(path, data, force=force)

    monkeypatch.setattr(_io, "atomic_write", interrupted)
    monkeypatch.setattr(_io, "trajectory_csv", lambda traj: "time [s]\n0\n")
    with pytest.raises(KeyboardInterrupt):
        _io.write_trajectory(tmp_path / "r.csv", None, {})
    assert list(tmp_path.iterdir()) == []


def test_an_unwritable_path_is_one_line(tmp_path):
    with pytest.raises(ParameterError, match="cannot write"):
        _io.atomic_write(Path("/proc/mtaps-out.json"), "{}")


# --- plausible ranges ---


def test_every_parameter_has_a_plausible_range_holding_every_preset():
    for name in PRESETS:
        for control in CONTROLS:
            p = preset(name, "ss3", control)
            assert plausibility_warnings(p, p) == []
            for k in PARAMETERS:
                lo, hi = plausible_range(k, p)
                assert lo <= hi and math.isfinite(lo) and math.isfinite(hi)
    assert plausible_range("g", PROTOTYPE) == (9.7, 9.9)
    assert plausible_range("L1", preset("full-scale")) == pytest.approx((0.4, 10.0))


def test_implausible_values_warn_naming_value_and_range():
    for name, value in (("L1", 1e6), ("g", 1000.0), ("beta1", 1e6), ("theta2z", 720.0)):
        (w,) = plausibility_warnings(set_param(PROTOTYPE, name, value), PROTOTYPE, names=[name])
        assert f"{name} = {value:g}" in w and "plausible range [" in w
    assert safety_warnings(mass=1e9) and safety_warnings(safety_factor=1e-9)
    assert safety_warnings() == [] and set(SAFETY_PLAUSIBLE) == set(TABLE1)


def test_the_gains_plausible_ranges_follow_the_closed_loop():
    """K against the band at 0.01 and 60 deg of sway; B likewise at the pendulum's
    frequency and as B / K against its period; Ki, Ko up to a pull at the safe force:
    just inside is silent, just outside warns, 0 (off) is silent."""

    def warns(p, name, value):
        return plausibility_warnings(set_param(p, name, value), p, names=[name])

    for name in PRESETS:
        p = preset(name, "ss3", "hmclm")
        T, width = float(pendulum_period(p)), 2 * float(p.taglines.threshold[0])
        w = 2 * math.pi / T
        k_lo, k_hi = width / math.radians(WEAKEST_SWAY_DEG), width / math.radians(SATURATING_SWAY_DEG)
        assert plausible_range("K", p) == pytest.approx((k_lo, k_hi))
        cap = float(p.operators.safe_force - p.operators.taut_in)
        ki_hi = cap / (float(p.bodies.m2) * float(p.g) * w * math.radians(SATURATING_SWAY_DEG))
        assert plausible_range("Ki", p) == pytest.approx((0.0, ki_hi))
        for gain, lo, hi in (("K", k_lo, k_hi), ("Ki", 0.0, ki_hi), ("Ko", 0.0, ki_hi)):
            assert warns(p, gain, hi * 0.999) == [] and warns(p, gain, 0.0) == []
            assert f"{gain} = {hi * 1.001:g}" in warns(p, gain, hi * 1.001)[0]
            if lo:
                assert warns(p, gain, lo * 1.001) == [] and warns(p, gain, lo * 0.999)
        # B: at K's floor the band's floor binds, at K's ceiling the band's ceiling, and
        # between them (at 40 times K's floor) the time constant on both sides
        for k, b_lo, b_hi in ((k_lo, k_lo / w, None), (k_hi, None, k_hi / w),
                              (40 * k_lo, *(f * T * 40 * k_lo for f in TIME_CONSTANT_PERIODS))):
            at = set_param(p, "K", k)
            assert warns(at, "B", 0.0) == []
            if b_lo:
                assert warns(at, "B", b_lo * 1.001) == [] and warns(at, "B", b_lo * 0.999)
            if b_hi:
                assert warns(at, "B", b_hi * 0.999) == [] and warns(at, "B", b_hi * 1.001)
    # the full-scale numbers of docs/reliability.md
    full = preset("full-scale", "ss3", "hmclm")
    assert float(pendulum_period(full)) == pytest.approx(4.2555, abs=1e-3)
    assert plausible_range("K", full) == pytest.approx((2248.3, 1.349e7), rel=1e-3)
    assert plausible_range("B", full) == pytest.approx((2723.5, 2.7235e6), rel=1e-3)
    assert plausible_range("Ko", full)[1] == pytest.approx(144.38, rel=1e-3)


def test_every_committed_gain_table_row_is_plausible():
    """The tuned tables' gains (every row of every committed table with its preset, its
    payload mass and its control) lie inside the closed loop's ranges."""
    import csv

    from mtaps_jax._resources import resource
    from mtaps_jax.tuning.schedule import Schedule, sea_of

    rows, refused = 0, 0
    for entry in resource("tuning").iterdir():
        if not entry.name.endswith(".csv") or entry.name.endswith("-pareto.csv"):
            continue
        schedule = (Schedule.from_table(json.loads(resource("tuning", entry.name[:-4] + ".json").read_text()), "s")
                    if entry.name.startswith("sea-schedule") else None)
        for r in csv.DictReader(entry.read_text().splitlines()):
            p = with_payload_mass(preset(r["preset"], "calm", r["control"]), float(r["m2"]))
            for gain in ("K", "B", "Ki", "Ko"):
                p = set_param(p, gain, float(r[gain])) if r[gain] else p
            warned = plausibility_warnings(p, p, names=["K", "B", "Ki", "Ko"])
            if schedule is not None and warned:  # a sea-state schedule gives no such gains: that cell does not hold
                with pytest.raises(ParameterError, match="outside the closed loop's plausible range"):
                    schedule.at(r["kind"], *sea_of(r["sea"])[:3])
                refused += 1
                continue
            assert warned == [], (entry.name, r["sea"], r["kind"])
            rows += 1
    assert rows >= 28  # 21 in the four gains-* tables, 7 in the Pareto and schedule tables
    assert refused <= 2  # the sea-state schedule's two softest cells (Hs 4.5 m, Tp 8 s, 150 deg: K 1.9e3, 1.7e3)


def test_implausible_input_under_strict_exits_4_before_any_run(capsys):
    assert main(["simulate", "--strict", "--set", "L1=1e6"]) == 4  # would take minutes had it run
    err = capsys.readouterr().err
    assert "L1 = 1e+06 m is outside its plausible range" in err and "nothing was run" in err


# --- conflicts ---


def test_a_name_given_twice_is_an_error():
    with pytest.raises(ParameterError, match="theta1 is given twice"):
        parse_initial_deg("theta1=10,theta1=20")
    with pytest.raises(ParameterError, match="K is given twice"):
        parse_assignments(["K=1", "K=2"], "--set")


def test_list_entries_empty_or_repeated_are_errors():
    for text in ("1e3,,2e3", "", ",", "1e3,"):
        with pytest.raises(ParameterError, match="an empty entry"):
            parse_list(text, "--K")
    with pytest.raises(ParameterError, match="appears twice"):
        parse_list("ss3,ss3", "--sea", str, "sea names")
    assert parse_list("1e3, 2e3", "--K") == [1e3, 2e3] and parse_list(None, "--K") is None


def test_gains_a_control_does_not_use_are_errors():
    with pytest.raises(ParameterError, match="Ki is a gain of control hmclm"):
        check_conflicts(_args(Ki=5.0), ["mtaps"])
    with pytest.raises(ParameterError, match="K is a gain"):
        check_conflicts(_args(set=["K=5"]), ["none"])
    with pytest.raises(ParameterError, match="--paper-safe-force and --set safe_force"):
        check_conflicts(_args(paper_safe_force=True, set=["safe_force=300"]), ["hmclm"])
    check_conflicts(_args(Ki=5.0), ["mtaps", "hmclm"])


def test_a_rigid_clamp_refuses_a_bent_start():
    with pytest.raises(ParameterError, match="with the rigid clamp"):
        check_initial({"theta1": 10.0}, rigid=True)
    check_initial({"theta1": 10.0, "theta2": 10.0}, rigid=True)
    check_initial({"theta1": 10.0}, rigid=False)


def test_an_option_a_command_does_not_take_is_an_error(capsys):
    assert main(["params", "--sea", "ss3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not take --sea ss3" in err


# --- no tracebacks ---


def test_sidecar_fields_of_the_wrong_form_name_file_and_field(tmp_path):
    path = tmp_path / "r.csv.json"
    for meta, field in (([1], "JSON object"), ({"noise": "theta1"}, "noise"), ({"noise": {"theta1": -1}}, "noise.theta1"),
                        ({"control": ["mtaps"]}, "control"), ({"initial_state_deg": {"theta1": "x"}}, "initial_state_deg")):
        with pytest.raises(ParameterError, match=field) as err:
            check_metadata(meta, path)
        assert str(path) in str(err.value)


def test_ctrl_c_exits_130_in_one_line(capsys, monkeypatch):
    from mtaps_jax.commands import safety

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(safety, "run", interrupted)
    assert main(["safety"]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err


# --- memory ---


def test_available_memory_is_meminfos_else_the_physical_memory(tmp_path, monkeypatch):
    from mtaps_jax import _memory

    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       24683712 kB\nMemFree:         1000 kB\nMemAvailable:   2048 kB\n")
    monkeypatch.setattr(_memory, "MEMINFO", str(meminfo))
    assert _memory.available_bytes() == 2048 * 1024
    monkeypatch.setattr(_memory, "MEMINFO", str(tmp_path / "missing"))
    fallback = _memory.available_bytes()  # os.sysconf's physical memory, or None where it is unknown
    assert fallback is None or fallback > 0
    monkeypatch.setattr(_memory, "available_bytes", lambda: None)
    _memory.check_memory(1e30, "a job", "give less")  # unknown: no check


class _WouldSolve(Exception):
    pass


def _stop(*args, **kwargs):
    raise _WouldSolve


def test_a_job_beyond_the_machines_memory_is_refused_before_any_compile(capsys, monkeypatch):
    """Each command estimates its peak from the sizes it is about to make and refuses
    it, naming the estimate, the memory available and the options that shrink it; a
    small job on the same machine goes on to its solve."""
    from mtaps_jax import _memory
    from mtaps_jax.analysis import batch
    from mtaps_jax.commands import simulate

    monkeypatch.setattr(_memory, "available_bytes", lambda: 10**9)  # a machine with 1 GB free
    monkeypatch.setattr(simulate, "_batch_simulate", _stop)
    monkeypatch.setattr(batch, "evaluate_batch", _stop)
    with pytest.raises(_WouldSolve):
        main(["simulate", "--duration", "20", "--sea", "calm"])
    with pytest.raises(_WouldSolve):
        main(["batch-eval", "--duration", "20", "--K", "1e3,2e3"])
    capsys.readouterr()
    assert main(["simulate", "--duration", "100000", "--save-rate", "20", "--sea", "calm"]) == 2
    err = capsys.readouterr().err
    assert "simulate's 2 run(s) of 100000 s (4,000,001 samples each" in err and "GB of memory at its peak" in err, err
    assert "more than the 1 GB this machine has available" in err and "a lower --save-rate" in err, err
    assert "compiling" not in err  # refused before the solve is announced
    monkeypatch.setattr(_memory, "available_bytes", lambda: 10**8)  # 100 MB
    assert main(["batch-eval", "--sea", "ss3-irregular", "--K", "1e3,2e3,4e3"]) == 2
    err = capsys.readouterr().err
    assert "batch-eval's 64 runs of 1200 s (their sea tables) needs about 332 MB" in err and "fewer runs (--seeds" in err, err
    assert main(["sea", "--duration", "1e5"]) == 2
    err = capsys.readouterr().err
    assert "the series of sea 'stewart-table2' over 100000 s (1,000,001 samples at 10 Hz) needs about 192 MB" in err, err
    assert "give a shorter --duration" in err
    assert main(["sea", "--duration", "600", "--json"]) == 0


def test_identify_names_optimiser_iterations(capsys):
    assert main(["identify", "--table2", "--max-steps", "0"]) == 2
    assert "--max-iterations (optimiser steps) must be >= 1" in capsys.readouterr().err


# --- help ---


def test_every_option_names_its_default():
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert set(sub.choices) == {m.__name__.rsplit(".", 1)[1].replace("_", "-") for m in COMMANDS}
    for name, parser in sub.choices.items():
        for action in parser._actions:
            if action.option_strings and action.dest != "help" and action.dest != "strict":
                assert "default" in (action.help or ""), f"mtaps {name} {action.option_strings[0]}: no default"


# --- properties ---

text = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=40)
assignment_text = st.lists(st.one_of(text, st.builds(lambda a, b: f"{a}={b}", st.sampled_from(
    ["K", "theta1", "psi2", "L1", "", " "]), st.one_of(text, st.floats().map(repr)))), max_size=4).map(",".join)


@PROPERTY
@given(assignment_text)
def test_parsers_raise_only_parameter_error(s):
    for parse in (lambda: parse_assignments([s], "--set"), lambda: parse_initial_deg(s), lambda: parse_list(s, "--K"),
                  lambda: parse_list(s, "--sea", str, "sea names"), lambda: out_prefix(s, "--out", (".csv", ".json"))):
        try:
            parse()
        except ParameterError:
            pass


json_values = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | text,
                           lambda c: st.lists(c, max_size=3) | st.dictionaries(text, c, max_size=3), max_leaves=8)
sidecar_docs = st.one_of(json_values, st.fixed_dictionaries({}, optional={
    k: json_values for k in ("preset", "control", "control_law", "clamp", "parameters", "noise", "initial_state_deg",
                             "frames")}))


@PROPERTY
@given(sidecar_docs, st.lists(text, min_size=0, max_size=12))
def test_the_record_reader_raises_only_parameter_error(tmp_path, meta, rows):
    path = tmp_path / "r.csv"
    path.write_text("\n".join(["time [s],roll [deg],pitch [deg],theta1 [deg]"] + rows))
    path.with_name("r.csv.json").write_text(json.dumps(meta))
    try:
        read_record(path)
    except ParameterError:
        pass


@PROPERTY
@given(st.sampled_from(sorted(PARAMETERS)), st.floats())
def test_parameter_validators_raise_only_parameter_error(name, value):
    try:
        p = check_params(set_param(PROTOTYPE, name, value))
        plausibility_warnings(p, PROTOTYPE)
    except ParameterError:
        pass


@PROPERTY
@given(st.dictionaries(st.sampled_from(sorted(TABLE1)), st.floats(), max_size=4))
def test_safety_raises_only_parameter_error(values):
    try:
        safety(**values)
        safety_warnings(**values)
    except ParameterError:
        pass


# --- errors by type: bad input 2, a failure at run time 3, anything else a traceback ---


@pytest.mark.parametrize("failure", [SolveError, FitError, TuneError])
def test_a_failure_at_run_time_exits_3_in_one_line(capsys, monkeypatch, failure):
    from mtaps_jax.commands import safety as safety_command

    def fails(args):
        raise failure("mtaps_jax: the model fails to solve at the starting point\nsecond line")

    monkeypatch.setattr(safety_command, "run", fails)
    assert main(["safety"]) == 3
    err = capsys.readouterr().err
    assert err.startswith("mtaps: error: mtaps_jax: the model fails to solve at the starting point")
    assert "second line" not in err and "Traceback" not in err


def test_an_unexpected_exception_keeps_its_traceback(monkeypatch):
    from mtaps_jax.commands import safety as safety_command

    def bug(args):
        raise ZeroDivisionError("a bug, not a failed solve: mtaps_jax: in its text")

    monkeypatch.setattr(safety_command, "run", bug)
    with pytest.raises(ZeroDivisionError):  # not sorted by its message's text
        main(["safety"])


def test_run_time_failures_are_solve_errors_not_bad_input():
    assert issubclass(FitError, SolveError) and issubclass(TuneError, SolveError)
    assert not issubclass(SolveError, ParameterError) and not issubclass(ParameterError, SolveError)
