"""Gain tuning (`tuning.problem`, `.measures`, `.search`, `.table`): on a small problem (4 members, a 10 s
horizon, a few iterations), the returned gains meet every constraint on the exact law
and improve on where the refinement started; the augmented Lagrangian drives an
infeasible start to feasibility; the smooth measures' forward-mode Jacobian matches
central differences; the verification members are new; an interrupted tune resumes
to the same rows."""

import dataclasses
import functools
import json
import math

import jax
import jax.numpy as jnp
import notebooks as nbrun
import numpy as np
import optax
import pytest

from mtaps_jax.analysis.engine import default_engine
from mtaps_jax.tuning import files as gf
from mtaps_jax.tuning import measures as TM
from mtaps_jax.tuning import problem as TP
from mtaps_jax.tuning import search as TS
from mtaps_jax.tuning import table as gt

JACOBIAN_RTOL = 1e-3
"""Forward-mode Jacobian against central differences, both through solves at
`JACOBIAN_SOLVE_RTOL`: measured 6e-5 (relative, floored at 1e-3). An adaptive solve's
result moves with its parameters smoothly between the points where its accepted
steps change, and by about rtol |f| at them: differences see those jumps as noise of
about rtol |f| / (FD_STEP |f'|), the tangent (of the discrete solve) does not. At the
tuning's rtol 1e-6 that noise is near 0.1 for an objective of 13 and the measured gap
0.04; at 1e-10 it is 1e-5, near the 6e-5 measured."""
JACOBIAN_SOLVE_RTOL = 1e-10
TANGENT_GAP = 5e-3
"""The tuner's own Jacobian (at `TUNE_RTOL`, the tangents held to
`measures.TANGENT_RTOL`) against the one at `JACOBIAN_SOLVE_RTOL` (relative 2-norm per
output, floored at 1e-3): measured 6.3e-4 (3.4e-3 by plain forward mode through the
solver, whose tangents' error no controller held), the accuracy of the gradient Adam
follows."""
FD_STEP = 1e-4

SMALL = TP.Problem(
    preset="full-scale", duration=10.0, verify_duration=10.0, phases=2, draws=2, verify_members=4,
    search=TP.Search(screen=8, screen_members=2, starts=1, iterations=4, rounds=2),
)


@pytest.fixture(scope="module")
def rows():
    return gt.tune_rows(SMALL, ["ss3"], ["mtaps"])


def test_the_returned_gains_meet_every_constraint_and_improve_on_the_start(rows):
    (r,) = rows
    assert r["violated"] == "" and all(v == 0 for v in r["violations"].values())
    assert r["worst_headroom_N"] > 0 and r["worst_min_cable_ratio"] > SMALL.limits.slack_fraction
    assert all(v <= 0 for v in r["robust_constraints"].values())
    (hist,) = r["history"]
    assert min(h["objective"] for h in hist[1:]) < hist[0]["objective"]
    # the tuned gains beat the preset's gains, which the real winch destabilises
    tuner = TS.Tuner(SMALL, "ss3", "mtaps", {})
    start, tuned = tuner.robust(np.stack([np.zeros(2), tuner.x_of(r)]))
    assert tuned[0] < start[0]
    for key in ("K", "B", "reduction_mean_pct", "worst_reduction_mean_pct"):
        assert r[key] is not None and np.isfinite(r[key]), key
    # a 10 s horizon may end before the initial sway settles: then None, never NaN or inf
    assert r["transient_settling_s"] is None or 0 <= r["transient_settling_s"] <= SMALL.duration


HEADROOM_MARGIN = np.array([0.35, 0.0, 0.0])
"""A band margin of 35 % of its width: the band's measure is (command - (top -
headroom x width)) / width, so that this margin on SMALL's 5 % headroom is a
headroom of 40 %, without a new compiled problem (the headroom is part of
`Problem.traced`; the margin is an argument)."""


def test_an_infeasible_start_is_driven_to_feasibility():
    """With 40 % of each band kept free (`HEADROOM_MARGIN`), K = B = 120,000 (stable
    with the winch) asks the lines for more than the band allows in positioning (the
    constraint's measure is positive on the exact law); the refinement ends feasible
    on the smooth measures and on the exact law."""
    problem = dataclasses.replace(SMALL, search=dataclasses.replace(SMALL.search, iterations=24, rounds=4,
                                                                    learning_rate=0.3))
    # the default rho (100, on the objective over its start's value): feasible from iteration 17 of 24
    tuner = TS.Tuner(problem, "ss3", "mtaps", {})
    x0 = tuner.x_of({"K": 1.2e5, "B": 1.2e5})
    v0 = tuner.robust(x0, HEADROOM_MARGIN)[0]
    assert v0[1] > 0, "the start must be infeasible for this test to mean anything"
    state = tuner.refine(x0, margin=HEADROOM_MARGIN)
    assert state.history[0]["constraints"][0] > 0
    assert state.best is not None, [h["constraints"] for h in state.history]
    exact = tuner.robust(np.asarray(state.best["x"]), HEADROOM_MARGIN)[0]
    assert np.all(exact[1:] <= 0)


def test_the_refinement_s_jacobian_matches_central_differences():
    tuner = TS.Tuner(SMALL, "ss3", "mtaps", {})
    x = tuner.x_of({"K": 1.2e5, "B": 6e4})
    coarse = tuner.value_and_jacobian(x)[2]
    tuner.fwd = dataclasses.replace(tuner.fwd, rtol=JACOBIAN_SOLVE_RTOL, atol=1e-2 * JACOBIAN_SOLVE_RTOL)
    tuner.tangent_rtol = JACOBIAN_SOLVE_RTOL
    values, _, jac = tuner.value_and_jacobian(x)
    gap = np.linalg.norm(coarse - jac, axis=1) / np.maximum(np.linalg.norm(jac, axis=1), 1e-3)
    np.testing.assert_array_less(gap, TANGENT_GAP)
    for k in range(2):
        e = np.zeros(2)
        e[k] = FD_STEP
        fd = (tuner.value_and_jacobian(x + e)[0] - tuner.value_and_jacobian(x - e)[0]) / (2 * FD_STEP)
        scale = np.maximum(np.abs(fd), 1e-3)
        np.testing.assert_array_less(np.abs(jac[:, k] - fd) / scale, JACOBIAN_RTOL)


def test_members_are_seeded_and_the_verification_members_are_new():
    base = TP.nominal(SMALL, "ss3", "mtaps")
    a = TP.members(base, SMALL, 4, 0)
    b = TP.members(base, SMALL, 4, 0)
    v = TP.members(base, SMALL, 4, 1)
    assert np.array_equal(np.asarray(a.sea.phase), np.asarray(b.sea.phase))
    assert np.array_equal(np.asarray(a.bodies.m2), np.asarray(b.bodies.m2))
    assert not np.any(np.isclose(np.asarray(a.bodies.m2)[:, None], np.asarray(v.bodies.m2)[None]))
    m2 = np.asarray(a.bodies.m2) / float(base.bodies.m2)
    assert np.all(np.abs(m2 - 1) <= 0.2) and np.ptp(m2) > 0.05
    # the tuning batch is phases x draws: each phase with every draw
    assert np.array_equal(np.asarray(a.sea.phase)[0], np.asarray(a.sea.phase)[1])


class _Stop(Exception):
    pass


def _interrupted_and_resumed(problem, folder, marker: str, seen: list | None = None):
    """A one-row tune stopped at the first progress line holding `marker`, then
    resumed from its checkpoint: (the checkpoint's state when stopped, the rows); the
    progress lines up to the stop go to `seen`."""

    def report(text):
        if seen is not None:
            seen.append(text)
        if marker in text:
            raise _Stop

    with pytest.raises(_Stop):
        gt.tune_rows(problem, ["ss3"], ["mtaps"], checkpoint=gt.Checkpoint(folder, "digest"), report=report)
    resumed = gt.Checkpoint(folder, "digest")
    assert resumed.load()
    state = json.loads(json.dumps(resumed.state))
    return state, gt.tune_rows(problem, ["ss3"], ["mtaps"], checkpoint=resumed)


def test_an_interrupted_tune_resumes_to_the_same_rows(rows, tmp_path):
    seen = []
    state, again = _interrupted_and_resumed(SMALL, tmp_path, "iteration 2/", seen)
    assert state["current"]["starts"]
    # a line per stage, a terminal or not: the plan, the reference, the screen begun and done, each iteration
    assert seen[0].startswith("1 row(s) to tune of 1; each: the uncontrolled runs of its")
    assert [line.split(": ", 1)[1].split(" ")[0] for line in seen[1:]] == [
        "solving", "screening", "screened", "refine", "refine"], seen
    for key in ("K", "B", "reduction_mean_pct", "worst_reduction_mean_pct", "worst_headroom_N", "history"):
        assert again[0][key] == rows[0][key], key
    with pytest.raises(TP.ParameterError, match="another configuration"):
        gt.Checkpoint(tmp_path, "other").load()


def test_a_tune_interrupted_in_its_second_start_resumes_to_the_same_rows(tmp_path):
    """With two starts, each picked after the one before it has run (`next_start`),
    an interruption in the second start resumes to the uninterrupted rows: the same
    starts, histories and gains."""
    problem = dataclasses.replace(SMALL, search=dataclasses.replace(SMALL.search, starts=2))
    whole = gt.tune_rows(problem, ["ss3"], ["mtaps"])
    assert len(whole[0]["starts"]) == 2 and whole[0]["starts"][0]["joined"] is False
    state, again = _interrupted_and_resumed(problem, tmp_path, "refine start 2/2 iteration 1/")
    assert len(state["current"]["starts"]) == 2
    for key in ("starts", "history", "K", "B", "reduction_mean_pct"):
        assert again[0][key] == whole[0][key], key


def test_the_table_files_are_written_from_the_rows(rows):
    """The CSV, Markdown and strict JSON of a table, and its convergence plot."""

    from mtaps_jax.commands._common import dumps

    csv = gf.table_csv(rows)
    assert csv.splitlines()[0].split(",")[:10] == ["preset", "control", "kind", "sea", "m2", "sbp_length",
                                                   "K", "B", "Ki", "Ko"]
    assert len(csv.splitlines()) == 2
    doc = {"preset": "full-scale", "winch_tau_s": 0.2, "winch_rate_N_per_s": 4709.0, "members": 4,
           "verify_members": 4, "verify_duration_s": 10.0, "risk": "mean", "seed": 0}
    md = gf.table_markdown(rows, doc)
    assert "| ss3 | mtaps | mtaps |" in md and "tau 0.5 s" in md
    assert json.loads(dumps({"rows": rows}))["rows"][0]["K"] == rows[0]["K"]
    assert gf.convergence_png(rows)[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name, preset", [("full-scale", "full-scale"), ("prototype", "prototype"),
                                          ("full-scale-irregular", "full-scale"),
                                          ("prototype-irregular", "prototype")])
def test_the_committed_configurations_are_valid(name, preset):
    from mtaps_jax.commands import parse, tune

    args = parse(["tune", "--config", name, "--out", "unused"])  # packaged: named, not a path
    problem, seas, controls, masses, targets = tune.problem_from(tune.read_config(args.config), args)
    tune.check_problem(problem, seas, controls, masses)
    assert problem.preset == preset and problem.phases * problem.draws == 64 and problem.verify_members == 256
    assert targets


def test_a_diverged_run_stops_and_counts_as_violating():
    """The preset's gains with the tuning winch diverge (docs/tuning.md, "Winch"): the
    solve stops at `STOP_DEG` with non-finite samples after it, in fewer steps, an
    error under `throw=True`; in the measures such a member costs `DIVERGED_COST`
    and violates the constraints."""
    import jax.numpy as jnp

    import mtaps_jax as m

    base = TP.nominal(SMALL, "ss3", "mtaps")
    ts = jnp.linspace(0.0, 60.0, 601)
    stop = m.SolverConfig(stop_deg=TM.STOP_DEG)
    stopped = m.simulate(base, ts, solver=stop, throw=False)
    free = m.simulate(base, ts, throw=False)
    q = np.asarray(stopped.q)
    assert np.all(np.isfinite(q[0])) and not np.all(np.isfinite(q[-1]))
    assert np.nanmax(np.abs(np.degrees(np.asarray(free.q)))) > TM.STOP_DEG  # it does diverge
    assert int(stopped.num_steps) < int(free.num_steps)
    with pytest.raises(Exception, match="non-finite"):
        m.simulate(base, ts, solver=stop).q.block_until_ready()
    batch = TP.members(base, SMALL, 1, 0)
    y0 = TP.scenarios(batch, SMALL)
    ref = TM.reference(batch, ts, m.SolverConfig())
    values, parts = TM.measures(batch, y0, ts, stop, ref, SMALL)
    assert bool(parts["diverged"][0]) and float(values[0]) == TM.DIVERGED_COST
    assert np.all(np.isfinite(np.asarray(values))) and float(values[1]) > 0


REPRODUCE_PCT = 1e-4  # % of reduction: a row's nominal figures and `mtaps simulate` solve alike but not in
# one batch (measured 3e-7 % on the full-scale ss3 row at 120 s); the settling time is read identically


def test_mtaps_simulate_reproduces_a_rows_nominal_figures(rows, capsys):

    from mtaps_jax.cli import main

    r = rows[0]
    argv = ["simulate", "--preset", r["preset"], "--sea", r["sea"], "--control", r["control"],
            "--set", f"K={r['K']!r}", "--set", f"B={r['B']!r}", "--set", f"winch_tau={r['winch_tau_s']!r}",
            "--set", f"winch_rate={r['winch_rate_N_per_s']!r}", "--duration", f"{SMALL.check_duration:g}",
            "--json", "--quiet"]
    assert main(argv) == 0
    rest = json.loads(capsys.readouterr().out)
    assert abs(rest["reduction_pct"]["mean"] - r["reduction_mean_pct"]) < REPRODUCE_PCT
    a = SMALL.initial_sway_deg
    assert main(argv + ["--initial-deg", f"theta1={a:g},theta2={a:g}"]) == 0
    sway = json.loads(capsys.readouterr().out)
    if r["transient_settling_s"] is None:  # not settled within the short run: the same in both
        assert sway["transient_settling_s"] is None
    else:
        assert sway["transient_settling_s"] == pytest.approx(r["transient_settling_s"], abs=1e-6)


FIT_DRAWS = 4000
DRAW_SIGMAS = 5.0  # a sample moment's tolerance in its standard errors: std of a std ~ 1/sqrt(2n), of a
# correlation ~ 1/sqrt(n); five of them fail by chance about once in a million


@pytest.fixture(scope="module")
def fit_file(tmp_path_factory):
    """A real identification result: `mtaps identify` on a synthetic prototype record."""
    from pathlib import Path

    from mtaps_jax.cli import main

    out = tmp_path_factory.mktemp("fit") / "fit.json"
    rec = Path(__file__).resolve().parent.parent / "data" / "synthetic" / "proto_swing.csv"
    assert main(["identify", str(rec), "--free", "L1,cable_damping", "--duration", "6", "--starts", "1",
                 "--out", str(out), "--quiet"]) in (0, 4)
    return out


def test_from_fit_draws_the_identifications_estimates_and_covariance(fit_file):

    doc = json.loads(fit_file.read_text())
    assert doc["preset"] == "prototype"
    with pytest.raises(TP.ParameterError, match="the fit is of the prototype preset"):
        TP.fit_draws(doc, "full-scale", str(fit_file))
    from mtaps_jax.commands import parse, tune

    args = parse(["tune", "--preset", "prototype", "--sea", "stewart-table2", "--from-fit", str(fit_file),
                  "--verify-members", str(FIT_DRAWS), "--out", "unused"])
    problem = tune.problem_from({}, args)[0]
    assert problem.fit.names == ("L1", "cable_damping")
    base = TP.nominal(problem, "stewart-table2", "mtaps")
    est = {n: doc["estimates"][n]["value"] for n in problem.fit.names}
    assert float(base.bodies.L1) == pytest.approx(est["L1"], rel=1e-12)
    batch = TP.members(base, problem, FIT_DRAWS, 1)
    logs = np.log(np.stack([np.asarray(batch.bodies.L1), np.asarray(batch.bodies.cable_damping)], 1))
    cov = np.array(doc["covariance"]["internal"])
    se = np.sqrt(np.diag(cov))
    assert np.all(np.abs(logs.mean(0) - np.log(list(est.values()))) < DRAW_SIGMAS * se / np.sqrt(FIT_DRAWS))
    assert np.all(np.abs(logs.std(0) / se - 1) < DRAW_SIGMAS / np.sqrt(2 * FIT_DRAWS))
    rho = cov[0, 1] / (se[0] * se[1])
    assert abs(np.corrcoef(logs.T)[0, 1] - rho) < DRAW_SIGMAS / np.sqrt(FIT_DRAWS)
    # the spread's other parameters are still drawn within +-20 %
    m2 = np.asarray(batch.bodies.m2) / float(base.bodies.m2)
    assert np.all(np.abs(m2 - 1) <= 0.2) and np.ptp(m2) > 0.3


@pytest.mark.parametrize("damage, match", [
    (lambda d: d["covariance"].update(internal=[[1.0]]), r"covariance.internal must be a 2 x 2 list"),
    (lambda d: d["covariance"].update(internal="none"), r"covariance.internal must be a 2 x 2 list"),
    (lambda d: d["covariance"].update(edge=[[1.0, "x"], [0.0, 1.0]]), r"covariance.edge must be a 2 x 2 list"),
    (lambda d: d["covariance"].update(names="L1"), "covariance.names must be a list"),
    (lambda d: d.update(estimates=[1.0, 2.0]), "estimates must be an object"),
    (lambda d: d.update(estimates={"L1": 1.5}), "estimates must be an object"),
])
def test_a_malformed_fit_is_refused_by_name(fit_file, damage, match):
    """`--from-fit` with a covariance of the wrong shape or type, or estimates of
    another structure: one `ParameterError` naming the field, never a traceback."""
    doc = json.loads(fit_file.read_text())
    assert len(doc["covariance"]["names"]) == 2
    damage(doc)
    with pytest.raises(TP.ParameterError, match=match):
        TP.fit_draws(doc, "prototype", str(fit_file))


def test_the_pareto_sweep_trades_sway_for_effort(rows):
    """From a row's gains, a large effort weight refines towards less line swing than
    no effort weight does (the first Adam steps follow the objective's gradient, the
    effort's or the sway's and settling's); both points carry their figures, and the
    table's Pareto files are written from them."""
    problem = dataclasses.replace(SMALL, pareto=(0.0, 100.0),
                                  search=dataclasses.replace(SMALL.search, iterations=6))
    tuner = TS.Tuner(problem, "ss3", "mtaps", {})
    x = tuner.x_of(rows[0])
    points = gt.pareto_points(problem, tuner, x, {}, gt.Checkpoint(None, ""), lambda text: None, 0.0)
    assert [p["weight"] for p in points] == [0.0, 100.0] and {p["term"] for p in points} == {"effort"}
    low, high = points
    assert high["line_swing_pct"] < low["line_swing_pct"]
    assert np.allclose(tuner.terms, TM.term_weights(problem.weights))  # the row's weights are restored
    for p in points:
        assert all(p[k] is None or np.isfinite(p[k]) for k in gf.PARETO_FIGURES)
    table = [{**rows[0], "pareto": points}]
    assert len(gf.pareto_csv(table).splitlines()) == 3
    assert gf.pareto_png(table)[:8] == b"\x89PNG\r\n\x1a\n"


def test_set_reaches_every_member_and_the_kappa_study_sets_the_joint():
    """`--set` (Problem.overrides) changes the preset for the whole tune; the kappa
    study's pairs give the elastic joint at kappa m2 g L2."""
    import importlib.util
    from pathlib import Path

    from mtaps_jax.commands import parse, tune

    path = Path(__file__).resolve().parent.parent / "tuning" / "kappa_study.py"
    spec = importlib.util.spec_from_file_location("kappa_study", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    problem = dataclasses.replace(SMALL, overrides=study.kappa_overrides(30.0, SMALL))
    base = TP.nominal(problem, "ss3", "mtaps")
    b = base.bodies
    assert not base.rigid_clamp
    assert float(b.joint_stiffness) / (float(b.m2) * study.G * float(b.L2)) == pytest.approx(30.0, rel=1e-12)
    batch = TP.members(base, problem, 4, 0)
    assert not batch.rigid_clamp and np.all(np.abs(np.asarray(batch.bodies.joint_stiffness) / float(b.joint_stiffness)
                                                   - 1) <= 0.2)
    assert TP.nominal(dataclasses.replace(SMALL, overrides=study.kappa_overrides(None, SMALL)), "ss3",
                     "mtaps").rigid_clamp
    args = parse(["tune", "--set", "L1=2.5", "--set", "rigid_clamp=0", "--out", "unused"])
    p = tune.problem_from({"set": {"L1": 3.0}}, args)[0]  # the command line wins over the file
    assert dict(p.overrides) == {"L1": 2.5, "rigid_clamp": 0.0}
    assert float(TP.nominal(p, "ss3", "mtaps").bodies.L1) == 2.5


def test_a_verification_over_a_constraint_backs_off(monkeypatch):
    """When verification finds members over the band, the row tightens the band by 1.5
    times the worst excess (plus the smooth maximum's width; at least enough that the
    verified gains fail the tightened robust batch), refines again and
    verifies afresh: here the first verification is made to report every member 50 N
    over, the second is the real one."""
    calls = []
    real = gt.verify

    def verify(*args, **kw):
        m, ideal = real(*args, **kw)
        if kw.get("real", True):  # not the kept gains' ideal-winch figures
            if not calls:
                m = {**m, "tension_margin_N": m["tension_margin_N"] * 0 - 50.0}
            calls.append(1)
        return m, ideal

    monkeypatch.setattr(gt, "verify", verify)
    (r,) = gt.tune_rows(SMALL, ["ss3"], ["mtaps"])
    tuner = TS.Tuner(SMALL, "ss3", "mtaps", {})
    width = float(np.max(np.asarray(tuner.base.taglines.band[1] - tuner.base.taglines.band[0])))
    first = r["verifications"][0]
    assert first["violations"]["band"] == 4 and first["margins"]["band"] == 0
    e, g = 50.0 / width, first["robust_constraints"]["band"]
    want = max(1.5 * e, 1.5 * (e - g)) + TM.SMOOTH_MAX_WIDTH
    assert r["backoff_margins"]["band"] == pytest.approx(want, rel=1e-12)
    assert r["backoff_margins"]["operator"] == 0 and r["backoff_margins"]["slack"] == 0
    assert len(r["verifications"]) == len(calls)
    assert len(r["history"]) == SMALL.search.starts + 1  # the back-off's refinement is recorded
    if len(calls) == 2:  # the tightened search found other gains: verified afresh, for real
        assert r["violated"] == ""
    else:  # it kept the verified gains: their (forced) verdict stands
        assert len(calls) == 1 and "band in 4 of 4" in r["violated"]


SWING_RTOL = 1e-9
"""A sampled sine over whole periods has its RMS exactly (the discrete sum of sin^2
over a full period is half the count): only rounding remains."""


def test_the_line_swing_is_the_rms_about_the_mean_as_a_share_of_the_band():
    import jax
    import jax.numpy as jnp

    t = np.linspace(0.0, 10.0, 2000, endpoint=False)
    amp = np.array([300.0, 150.0, 0.0, 600.0])
    tension = 1200.0 + amp * np.sin(2 * np.pi * t)[:, None]
    width = 2000.0
    swing = TM.line_swing(jnp.asarray(tension)[None], jnp.full((1, 4), width), 1.0)[0]
    want = np.sqrt(np.mean((amp / np.sqrt(2) / width) ** 2))
    assert float(swing) == pytest.approx(want, rel=SWING_RTOL)
    # a line held still swings by the floor only, with a finite tangent
    still = jnp.full((1, 50, 4), 800.0)
    assert float(TM.line_swing(still, jnp.full((1, 4), width), 1.0)[0]) == pytest.approx(np.sqrt(TM.SWING_FLOOR))
    g = jax.grad(lambda s: TM.line_swing(still * s, jnp.full((1, 4), width), 1.0)[0])(1.0)
    assert np.isfinite(float(g))


def test_the_back_off_s_scaled_down_gains_command_less():
    """The back-off's fallback candidates (`BACKOFF_SHRINK`) rest on a weaker law
    commanding less: on an ss4 robust batch at gains whose band measure is positive,
    each scaled-down set's band measure is below the last."""
    tuner = TS.Tuner(SMALL, "ss4", "mtaps", {})
    x = tuner.x_of({"K": 4e5, "B": 4e5})
    xs = np.stack([x] + [x + np.log(f) for f in gt.BACKOFF_SHRINK])
    band = tuner.robust(xs)[:, 1]
    assert band[0] > 0, f"the test needs gains over the band, got {band}"
    assert np.all(np.diff(band) < 0), band


def test_a_start_stalls_only_when_its_feasible_steps_stop_improving():
    """`stalled`: no stop before `patience` steps, nor while the recent steps are all
    infeasible (a refinement on an active constraint approaches it from outside); a
    stop when the recent feasible steps do not improve on the best before them by
    `PATIENCE_RTOL`."""
    step = lambda f, ok: {"objective": f, "feasible": ok}  # noqa: E731
    flat = [step(2.0, True)] + [step(2.0 * (1 - TS.PATIENCE_RTOL / 2), True)] * 3
    assert not TS.stalled(flat[:3], 3)
    assert TS.stalled(flat, 3)
    assert not TS.stalled([step(2.0, True)] + [step(1.0, False)] * 3, 3)
    assert not TS.stalled([step(2.0, True)] + [step(1.0, False), step(1.9, True), step(1.0, False)], 3)
    assert TS.stalled([step(2.0, True)] + [step(1.0, False), step(2.1, True), step(1.0, False)], 3)
    assert not TS.stalled(flat, 0)  # patience 0: never
    assert not TS.stalled([step(1.0, False)] * 2 + [step(2.0, True)] * 3, 3)  # nothing feasible before the window


def test_starts_keep_apart_from_earlier_starts_paths():
    """`distance_to_path` is the distance to the polyline (its segments, not only its
    points); `next_start` takes the forced starts first, then the best-ranked
    screened set `START_SEPARATION` from every path, and None when none is."""
    line = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert TS.distance_to_path([1.0, 0.3], line) == pytest.approx(0.3)  # beside the segment, far from its ends
    assert TS.distance_to_path([3.0, 0.0], line) == pytest.approx(1.0)  # past its end
    assert TS.distance_to_path([1.0, 1.0], line[:1]) == pytest.approx(math.sqrt(2))  # one point
    xs = np.array([[0.0, 0.0], [1.0, 0.1], [0.2, 0.2], [1.0, 2.0], [3.0, 3.0]])
    order = [2, 0, 1, 3, 4]
    assert TS.next_start(xs, order, []) == 2
    assert TS.next_start(xs, order, [], forced=[4]) == 4
    near = TS.START_SEPARATION / 2
    assert TS.next_start(xs, order, [np.array([[0.2, 0.2], [1.0, 0.1 + near]])]) == 3  # 0 and 1 lie near that path
    assert TS.next_start(xs, order, [np.array([[0.0, 0.0], [3.0, 3.0]]), xs[[1, 3]]]) is None
    assert TS.joins([1.0, 0.05], [line]) and not TS.joins([1.0, 0.5], [line])


def test_the_keep_step_judges_the_tail_only_where_it_was_over_a_constraint():
    """`_candidates`: the last iterate, the tail iterates the smooth measures found
    infeasible, and the best feasible one."""
    hist = [{"x": [float(i), 0.0], "feasible": ok} for i, ok in enumerate([True, True, False, True])]
    state = TS.RefineState(x=np.array([9.0, 0.0]), opt=None, lam=np.zeros(3), rho=1.0, margin=np.zeros(3), it=4,
                          history=tuple(hist), best={"x": [1.0, 0.0], "objective": 1.0, "iteration": 1})
    got = [c.tolist() for c in gt._candidates(state)]
    assert got == [[9.0, 0.0], [2.0, 0.0], [1.0, 0.0]]
    assert gt.KEEP_TAIL == 3  # the tail the history above spans


def test_a_start_stops_where_it_joins_an_earlier_path():
    """A refinement whose first step lands on an explored path (a zig-zag covering
    the square around its start, every point within half its 0.1 spacing, under
    `MERGE_RADIUS`) stops there: one step, where it takes them all alone."""
    tuner = TS.Tuner(SMALL, "ss3", "mtaps", {})
    x0 = tuner.x_of({"K": 1.2e5, "B": 1.2e5})
    rows = [np.stack([np.linspace(-1, 1, 21)[:: 1 if j % 2 == 0 else -1], np.full(21, -1 + 0.1 * j)], 1)
            for j in range(21)]
    cover = x0 + np.concatenate(rows)
    assert TS.MERGE_RADIUS > 0.05
    assert tuner.refine(x0, explored=[cover]).it == 1
    alone = tuner.refine(x0, iterations=3)
    assert alone.it == 3 and not TS.joins(alone.x, [x0[None]], 1e-9)


def test_the_trust_region_rule_refines_the_robust_batch_and_resumes_from_its_checkpoint():
    """`search.step_rule = "trust-region"` on SMALL's robust batch: the tuner builds
    the rule (its first radius Adam's first step, 0.25 sqrt(2)), its first step
    lies on that radius, and a refinement saved after one step and read back by
    `Tuner.resume` takes the steps the uninterrupted one takes."""
    from mtaps_jax.tuning import trust as TR

    problem = dataclasses.replace(SMALL, search=dataclasses.replace(SMALL.search, step_rule="trust-region"))
    tuner = TS.Tuner(problem, "ss3", "mtaps", {})
    rule = tuner.refinement(4).optimizer
    assert isinstance(rule, TR.TrustRegion) and rule.radius == pytest.approx(0.25 * math.sqrt(2))
    x0 = tuner.x_of({"K": 1.2e5, "B": 1.2e5})
    first = tuner.refine(x0, iterations=1)
    assert np.linalg.norm(first.x - x0) == pytest.approx(rule.radius, rel=1e-9)  # the gradient step to the edge
    saved = tuner.resume(json.loads(json.dumps(first.to_json())))
    whole, resumed = tuner.refine(x0, iterations=3), tuner.refine(None, saved, iterations=3)
    assert resumed.to_json() == whole.to_json()
    assert int(whole.opt.accepted) >= 1 and np.all(np.isfinite(whole.opt.hessian))

QUADRATIC_TARGET = np.array([1.0, 2.0])
"""The unconstrained minimum of `_quadratic`'s objective."""
QUADRATIC_ATOL = 1e-3
"""The refinement's last and best iterates against the quadratic's constrained
optimum after 200 steps: measured 1e-4 (Adam's last steps, 1e-3 long, circle it)."""
MULTIPLIER_ATOL = 0.05
"""Its multiplier against the exact one (0.4 in the objective's start-scaled units):
measured 0.02, the multipliers' last update 20 steps before the end."""


def _quadratic(x, margin):
    """`Tuner.value_and_jacobian`'s stand-in: f = |x - (1, 2)|^2 under the one
    constraint x1 + x2 - 1 + margin <= 0, by hand, the one member never diverged."""
    f = float(np.sum((x - QUADRATIC_TARGET) ** 2))
    values = np.array([f, x[0] + x[1] - 1.0 + margin[0]])
    return values, {"cost": np.array([f]), "diverged": np.array([False])}, np.stack([2 * (x - QUADRATIC_TARGET),
                                                                                      np.ones(2)])


def _quadratic_refinement(iterations=200, every=20):
    import optax

    return TS.Refinement(optax.adam(optax.cosine_decay_schedule(0.1, iterations, alpha=0.01)), iterations, every,
                         penalty=10.0, growth=2.0)


def _run(refinement, state, steps=None):
    while not refinement.done(state) and (steps is None or steps > 0):
        state = refinement.step(state, *_quadratic(state.x, state.margin))
        steps = None if steps is None else steps - 1
    return state


@pytest.mark.parametrize("margin, optimum", [(0.0, [0.0, 1.0]), (0.5, [-0.25, 0.75])])
def test_the_refinement_finds_a_quadratic_s_constrained_optimum(margin, optimum):
    """`Refinement.init` and `step` on |x - (1, 2)|^2 subject to x1 + x2 <= 1 - margin,
    values and Jacobian by hand: the optimum is the target's projection on the line,
    (0, 1) or (-0.25, 0.75), where the multiplier of the objective over its start's
    value (5) is 2 (1 - x1) / 5 (grad f / 5 + lam grad g = 0); the best feasible
    iterate is there too."""
    r = _quadratic_refinement()
    state = _run(r, r.init(np.zeros(2), np.array([margin])))
    assert state.it == r.iterations and len(state.history) == r.iterations and state.scale == 5.0
    np.testing.assert_allclose(state.x, optimum, atol=QUADRATIC_ATOL)
    np.testing.assert_allclose(state.best["x"], optimum, atol=QUADRATIC_ATOL)
    assert state.best["objective"] == pytest.approx(np.sum((np.array(optimum) - QUADRATIC_TARGET) ** 2),
                                                    abs=QUADRATIC_ATOL)
    assert state.lam[0] == pytest.approx(2 * (1 - optimum[0]) / 5.0, abs=MULTIPLIER_ATOL)
    assert state.rho > r.penalty  # the iterates approach the edge from outside: rho grew


def test_a_refinement_step_leaves_its_state_as_it_was():
    """`Refinement.step` returns a new state: every state of a run from an infeasible
    start (the multipliers and rho updated at each step, the best feasible iterate
    found on the way) keeps the leaves it had when it was made, and none can be
    assigned to."""
    import copy

    import jax

    r = _quadratic_refinement(iterations=20, every=1)
    states = [r.init(np.zeros(2), np.array([1.5]))]
    leaves = [copy.deepcopy(jax.tree_util.tree_leaves(states[0]))]
    while not r.done(states[-1]):
        states.append(r.step(states[-1], *_quadratic(states[-1].x, states[-1].margin)))
        leaves.append(copy.deepcopy(jax.tree_util.tree_leaves(states[-1])))
    last = states[-1]
    assert not last.history[0]["feasible"] and last.best is not None and last.rho > r.penalty
    for k, (state, kept) in enumerate(zip(states, leaves)):
        now = jax.tree_util.tree_leaves(state)
        assert state.it == k and len(state.history) == k and len(now) == len(kept)
        for a, b in zip(now, kept):
            assert np.asarray(a).dtype == np.asarray(b).dtype and np.array_equal(a, b)
    with pytest.raises(dataclasses.FrozenInstanceError):
        states[1].x = np.zeros(2)  # type: ignore[misc]


def test_a_refinement_state_round_trips_through_its_json():
    """`RefineState.to_json` and `from_json`: through JSON text, every leaf comes back
    with its value and dtype (the optimiser's state, the multipliers, the margins,
    the history and the best iterate), and the steps from it are those from the
    state that was saved."""
    import jax

    r = _quadratic_refinement(iterations=20, every=3)
    saved = _run(r, r.init(np.zeros(2), np.array([0.5])), steps=7)
    back = TS.RefineState.from_json(json.loads(json.dumps(saved.to_json())), r.optimizer)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(saved)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(saved)):
        assert np.asarray(a).dtype == np.asarray(b).dtype and np.array_equal(a, b)
    assert back.to_json() == saved.to_json()
    assert _run(r, back).to_json() == _run(r, saved).to_json()


IRREGULAR_RMS_RTOL = 0.5
"""A member's roll RMS over a 10 s table against the nominal realisation's over the
same span: both are one short sample of the same spectrum (10 s is under one roll
period of ss3-irregular's 12.8 s peak), so only a gross error (a wrong scale, a zero
table) falls outside half of it."""


def test_an_irregular_sea_s_members_draw_new_seeds_and_its_row_is_judged_by_probabilities():
    """For an irregular sea the members are new realisations (seeds) of its spectrum,
    each tabulated over the runs; the phases x draws grid shares a realisation across
    a phase's draws, the verification draws others. A CI-sized tune of the row under
    the statistical constraints (`limits.exceedance_probability`): the refinement
    steps on the statistical excesses, the verification judges each constraint by
    its probability over the exposure (violated exactly when the probability exceeds
    the target), and the row carries each probability under its 95 % interval's top,
    the crossing check's verdict and the exposure it was judged over."""
    from mtaps_jax.sea import states as _seas

    sea = "ss3-irregular"
    base = TP.nominal(SMALL, sea, "mtaps")
    a = TP.members(base, SMALL, 4, 0, sea, SMALL.run_duration)
    b = TP.members(base, SMALL, 4, 0, sea, SMALL.run_duration)
    v = TP.members(base, SMALL, 4, 1, sea, SMALL.run_duration)
    ta, tv = np.asarray(a.sea.table), np.asarray(v.sea.table)
    assert ta.shape[0] == 4 and np.array_equal(ta, np.asarray(b.sea.table))
    assert np.array_equal(ta[0], ta[1]) and np.array_equal(ta[2], ta[3])  # draws of one realisation
    assert not np.allclose(ta[0], ta[2]) and not any(np.allclose(x, y) for x in ta for y in tv)
    start, step = float(a.sea.start[0]), float(a.sea.step[0])
    assert start == 0.0 and step * (ta.shape[1] - 1) >= SMALL.run_duration - 1e-9
    t = start + step * np.arange(ta.shape[1])
    roll = _seas.evaluate(_seas.parse_sea(sea, SMALL.preset), t)[0][0]
    rms = lambda x: np.sqrt(np.mean((x - x.mean()) ** 2))  # noqa: E731
    for x in ta[::2, :, 0]:
        assert abs(rms(x) / rms(roll) - 1) < IRREGULAR_RMS_RTOL
    m2 = np.asarray(a.bodies.m2) / float(base.bodies.m2)
    assert np.all(np.abs(m2 - 1) <= 0.2) and np.ptp(m2) > 0.05
    problem = dataclasses.replace(STATISTICAL, search=dataclasses.replace(STATISTICAL.search, screen=4, iterations=2,
                                                                          backoff=0))
    (r,) = gt.tune_rows(problem, [sea], ["mtaps"])
    target = problem.limits.exceedance_probability
    for c in TM.CONSTRAINTS:
        p, hi = r[f"p_{c}"], r[f"p_{c}_hi"]
        assert 0.0 <= p <= hi <= 1.0, (c, p, hi)
        assert r["violations"][c] == int(p > target), (c, p, r["violations"])
    assert r["exceedance"]["exposure_s"] == problem.limits.exposure_s
    assert r["exceedance"]["exceedance_probability"] == target
    assert r["crossing_check"] == "ok" or r["crossing_check"].startswith(("not checked", "FAILED"))
    (hist,) = r["history"]
    assert all(np.isfinite(h["objective"]) and len(h["constraints"]) == 3 for h in hist)
    assert r["violated"] == "" or "p " in r["violated"]  # a statistical row names its probabilities
    for key in ("reduction_mean_pct", "worst_reduction_mean_pct"):
        assert r[key] is not None and np.isfinite(r[key]), key


def test_the_pareto_sweep_sets_the_named_term_s_weight():
    """`pareto_term` picks the weight the sweep sets: a settle sweep at weight 0 keeps
    a point whose robust objective is that of the row's weights with settle's at 0."""
    problem = dataclasses.replace(SMALL, pareto=(0.0,), pareto_term="settle",
                                  search=dataclasses.replace(SMALL.search, iterations=2))
    tuner = TS.Tuner(problem, "ss3", "mtaps", {})
    (point,) = gt.pareto_points(problem, tuner, tuner.x_of({"K": 1.2e5, "B": 1.2e5}), {}, gt.Checkpoint(None, ""),
                                lambda text: None, 0.0)
    assert point["term"] == "settle" and point["weight"] == 0.0
    w = problem.weights
    tuner.terms = np.array([w.sway, 0.0, w.area, w.effort])
    assert tuner.robust(tuner.x_of(point))[0, 0] == pytest.approx(point["robust_objective"], rel=1e-12)
    tuner.terms = np.asarray(TM.term_weights(w))
    assert tuner.robust(tuner.x_of(point))[0, 0] != pytest.approx(point["robust_objective"], rel=1e-6)


class _Robust:
    """A stand-in for `Tuner.robust` over log-gains: objective -sum(x) (larger gains
    better), one band constraint sum(x) - edge (met at or below the edge)."""

    def __init__(self, edge):
        self.edge, self.calls = edge, 0

    def robust(self, xs, margin=None):
        self.calls += 1
        xs = np.atleast_2d(xs)
        return np.stack([-xs.sum(1), xs.sum(1) - self.edge, -np.ones(len(xs)), -np.ones(len(xs))], axis=1)


def test_a_kept_scaled_down_set_is_refined_between_its_factor_and_the_next():
    """`_finer_scale`: when the back-off keeps a `BACKOFF_SHRINK` candidate, the factors
    between it and the next larger one are tried, and the largest feasible is kept."""
    x = np.zeros(2)
    lo, hi = np.log(gt.BACKOFF_SHRINK[1]), np.log(gt.BACKOFF_SHRINK[0])
    stub = _Robust(edge=2 * (lo + 0.7 * (hi - lo)))  # the edge between the 0.8 and 0.64 sets
    cands = [x, x + 0.5] + [x + np.log(f) for f in gt.BACKOFF_SHRINK]
    values = stub.robust(np.stack(cands))
    pick = gt.best_candidate(values)
    assert pick == 3  # the 0.64 set, the largest feasible of the list
    cands, values, pick = gt._finer_scale(stub, x, cands, values, pick)
    listed = 2 + len(gt.BACKOFF_SHRINK)
    assert len(cands) == listed + gt.SCALE_STEPS and stub.calls == 2
    factors = np.exp(np.asarray(cands[listed:])[:, 0])
    assert np.all((factors < gt.BACKOFF_SHRINK[0]) & (factors > gt.BACKOFF_SHRINK[1]))
    kept = float(np.exp(cands[pick][0]))
    feasible = factors[2 * np.log(factors) <= stub.edge]
    assert kept == pytest.approx(feasible.max()) and kept > gt.BACKOFF_SHRINK[1]
    assert len(gt._distinct([x, x.copy(), x + 1, x])) == 2


def test_the_back_off_margin_makes_the_verified_gains_fail_the_tightened_batch():
    """`Tuner.backoff`: however far inside the robust batch the verified gains were,
    the tightened band puts them outside it, by at least the verification's excess;
    the margins it starts from are left as they were."""
    fake = type("T", (), {})()
    fake.base = TP.nominal(SMALL, "ss3", "mtaps")
    zero = TS.no_margin()
    width = float(np.max(np.asarray(fake.base.taglines.band[1] - fake.base.taglines.band[0])))
    m = {"diverged": np.zeros(3, bool), "tension_margin_N": np.array([100.0, -0.02 * width, 50.0]),
         "operator_margin_N": np.array([10.0, 20.0, 30.0]), "slack_margin": np.array([0.5, 0.4, 0.6])}
    inside = np.array([1.0, -0.3, -0.5, -0.6])  # the robust band measure 0.3 of the band's width inside
    margin, over = TS.Tuner.backoff(fake, zero, m, inside)
    assert over
    assert margin[0] == pytest.approx(1.5 * (0.02 + 0.3) + TM.SMOOTH_MAX_WIDTH)
    assert margin[1] == 0 and margin[2] == 0
    assert inside[1] + margin[0] > 0.02  # x now fails the tightened batch by more than its excess
    margin, over = TS.Tuner.backoff(fake, zero, m)  # without the robust values: 1.5 e + w
    assert over
    assert margin[0] == pytest.approx(1.5 * 0.02 + TM.SMOOTH_MAX_WIDTH)
    assert np.array_equal(zero, np.zeros(3))


@pytest.mark.parametrize("control, gains", [("mtaps", {"K": 3.3e5, "B": 7.7e4}),
                                            ("hmclm", {"K": 2.1e5, "B": 9.9e4, "Ki": 0.3, "Ko": 2.0})])
def test_the_verification_reference_depends_on_neither_gains_nor_control(control, gains):
    """`verification_reference` (one per sea, shared by its rows' verifications) equals
    the uncontrolled runs of verification members drawn around other gains and either
    control: the draws and the uncontrolled law ignore both, so sharing it changes no
    figure."""
    import jax

    base = TP.nominal(SMALL, "ss3", control, gains)
    rate, _ = TP._metrics.metric_rate(base)
    ts = TP._metrics.metric_times(SMALL.check_duration, rate)
    drawn = TM._reference(TP.members(base, SMALL, SMALL.verify_members, 1, "ss3", SMALL.check_duration), ts,
                         TM.SolverConfig())
    shared = TM.verification_reference(SMALL, "ss3", None, rate)
    for a, b in zip(jax.tree_util.tree_leaves(drawn), jax.tree_util.tree_leaves(shared)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _forced(real, over):
    """`verify` with its real-winch metrics made 50 N over the band wherever
    `over(control, gains)` holds, otherwise the real verification."""

    def verify(problem, sea, control, gains, m2=None, **kw):
        m, ideal = real(problem, sea, control, gains, m2, **kw)
        if m is not None and over(control, gains):
            m = {**m, "tension_margin_N": m["tension_margin_N"] * 0 - 50.0}
        return m, ideal

    return verify


def _pulling(control, gains):
    return control == "hmclm" and (gains["Ki"] > 0 or gains["Ko"] > 0)


def test_an_operators_row_over_a_constraint_falls_back_to_zero_gains(rows, monkeypatch):
    """When every operators' gain set that pulls is over the band on verification (made
    so here), the operators' row keeps the MTAPS row's K and B with K_i = K_o = 0,
    verified for real on its own members, and says so in its record and the table;
    the record keeps the search's gains (`tuned_gains`, the joint row's start)."""
    (mt,) = rows
    assert not any(mt["violations"].values())  # the fallback stands on a met MTAPS row
    monkeypatch.setattr(gt, "verify", _forced(gt.verify, _pulling))
    problem = dataclasses.replace(SMALL, search=dataclasses.replace(SMALL.search, backoff=0, iterations=2))
    key = (mt["m2"], "ss3", "hmclm-operators")
    r = gt._tune_row(problem, key, {(mt["m2"], "ss3", "mtaps"): mt}, gt.Checkpoint(None, ""), lambda text: None,
                     0.0, {})
    assert (r["K"], r["B"], r["Ki"], r["Ko"]) == (mt["K"], mt["B"], 0.0, 0.0)
    assert r["control"] == "hmclm" and r["violated"] == "" and "zero gains" in r["fallback"]
    assert r["verifications"][0]["violations"]["band"] == SMALL.verify_members  # the forced verdict
    assert r["verifications"][-1]["fallback"] == r["fallback"]
    tuned = r["tuned_gains"]
    assert tuned == r["verifications"][0]["gains"] and tuned["Ki"] > 0 and tuned["Ko"] > 0
    assert r["worst_headroom_N"] > 0 and np.isfinite(r["robust_objective"])
    assert "fallback: operators at zero gains" in gf.table_markdown([mt, r], {
        "preset": "full-scale", "winch_tau_s": 0.2, "winch_rate_N_per_s": 1.0, "members": 4, "verify_members": 4,
        "verify_duration_s": 10.0, "risk": "mean", "seed": 0})


def test_the_fallback_detaches_the_operators_when_their_taut_lines_break_a_constraint(rows, monkeypatch):
    """With the taut lines at zero gains over the band as well, the fallback is the
    MTAPS law with the MTAPS row's gains (and met, as that row was): its verification
    is the one the tune's `Runs` holds for that row, not computed again; when that is
    over too, there is no fallback."""
    (mt,) = rows
    tuner = TS.Tuner(SMALL, "ss3", "hmclm-operators", {"K": mt["K"], "B": mt["B"]})
    forced = _forced(gt.verify, lambda control, gains: control == "hmclm")
    calls = []

    def counted(problem, sea, control, gains, m2=None, **kw):
        calls.append(control)
        return forced(problem, sea, control, gains, m2, **kw)

    monkeypatch.setattr(gt, "verify", counted)
    runs = gt.Runs()
    mtaps_rows = runs.verify(SMALL, "ss3", "mtaps", {"K": mt["K"], "B": mt["B"]}, None, real=True)
    trail = []
    control, gains, m, values, note = gt.operators_off(SMALL, tuner, "ss3", mt, None, lambda text: None, trail, runs)
    assert control == "mtaps" and gains == {"K": mt["K"], "B": mt["B"]} and "detached" in note
    assert m is mtaps_rows and calls == ["mtaps", "hmclm"]  # the zero-gain option verified, the detached reused
    assert not any(TM.judge(m).values()) and [t["violations"]["band"] for t in trail] == [SMALL.verify_members, 0]
    assert values[0] == mt["robust_objective"]
    monkeypatch.setattr(gt, "verify", _forced(TM.verify, lambda control, gains: True))
    assert gt.operators_off(SMALL, tuner, "ss3", mt, None, lambda text: None, []) is None


def test_the_compiled_measures_see_only_the_fields_they_read():
    """`Problem.traced`, the jitted search's static argument, keeps the preset, weights,
    risk, headroom and slack limit and drops the rest (search, sizes, seed, spread,
    overrides, Pareto sweep, safe force), so that changing those does not recompile;
    and the measures of a problem trace to the same program as those of its traced
    view (a field read but not kept would differ as a constant)."""
    import jax
    import jax.numpy as jnp

    import mtaps_jax as m

    L1 = float(m.PARAMETERS["L1"].get(m.preset(SMALL.preset)))
    other = dataclasses.replace(
        SMALL, seed=3, phases=3, verify_members=8, pareto=(1.0,), overrides=(("L1", 1.05 * L1),),
        limits=dataclasses.replace(SMALL.limits, safe_force=200.0),
        search=dataclasses.replace(SMALL.search, iterations=9, learning_rate=0.1))
    assert other.traced == SMALL.traced and hash(other.traced) == hash(SMALL.traced)
    for changed in (dataclasses.replace(SMALL, risk="cvar:0.9"), dataclasses.replace(SMALL, preset="prototype"),
                    dataclasses.replace(SMALL, limits=dataclasses.replace(SMALL.limits, headroom=0.1)),
                    dataclasses.replace(SMALL, weights=dataclasses.replace(SMALL.weights, area=1.0))):
        assert changed.traced != SMALL.traced
    problem = dataclasses.replace(other, risk="cvar:0.5", limits=dataclasses.replace(other.limits, headroom=0.2))
    batch = TP.members(TP.nominal(problem, "ss3", "mtaps"), problem, 1, 0)
    y0 = TP.scenarios(batch, problem)
    ts = jnp.linspace(0.0, 2.0, 21)
    ref = jax.eval_shape(lambda b: TM.reference(b, ts, m.SolverConfig()), batch)

    def program(pr):
        return str(jax.make_jaxpr(lambda b, y, r: TM.measures(b, y, ts, m.SolverConfig(), r, pr))(batch, y0, ref))

    assert program(problem) == program(problem.traced)
    assert program(problem) != program(SMALL.traced)  # the risk and headroom do reach it


SHARDED_EXACT_RTOL = 1e-3
"""The same on the exact law (the verification's metrics): its clipped commands have
kinks where two compilations may take different valid step sequences, so they agree
to the solver's accuracy, not to rounding (measured 4.8e-5 on the exact law's robust
values)."""


@pytest.mark.slow
def test_a_tune_spread_over_two_cpu_devices_computes_what_one_device_does():
    """The tuner's members sharded over two forced CPU devices (in a subprocess: the
    flag must precede JAX's start), on the backend's engine: the search's values and
    Jacobian as on one device, and the exact law's robust values and the
    verification's metrics to the solver's accuracy."""
    import os
    import subprocess
    import sys
    import textwrap
    from pathlib import Path

    script = textwrap.dedent(
        """
        import json, sys
        import numpy as np
        import jax
        jax.config.update("jax_enable_x64", True)
        sys.path.insert(0, sys.argv[1])
        from test_tuning import SMALL, _tuner_outputs
        assert jax.device_count() == 2, jax.devices()
        out, tuner = _tuner_outputs()
        assert tuner.batch.bodies.m1.sharding.spec == jax.sharding.PartitionSpec("batch")
        assert tuner.y0.sharding.spec == jax.sharding.PartitionSpec("batch")
        print(json.dumps({k: np.asarray(v).tolist() for k, v in out.items()}))
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    cache = os.environ.get("MTAPS_JAX_CACHE", "off")
    if cache != "off":  # the verification's one-device programs are those of this process
        env.update(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5")
    r = subprocess.run([sys.executable, "-c", script, str(Path(__file__).parent)], capture_output=True, text=True,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    two = json.loads(r.stdout.strip().splitlines()[-1])
    one = _one_device_outputs(None)  # the subprocess's engine: the backend's
    assert set(two) == set(one)
    gaps = {}
    for k, v in one.items():
        a, b = np.asarray(two[k], float), np.asarray(v, float)
        assert a.shape == b.shape and np.array_equal(np.isfinite(a), np.isfinite(b)), k
        f = np.isfinite(b)
        gaps[k] = float(np.max(np.abs(a - b)[f] / np.maximum(1.0, np.abs(b[f])), initial=0.0))
    for k, gap in gaps.items():
        # one device runs its members in a lax.map, two in a shard_map of one: the same solve compiled into two
        # programs, whose steps may part at a rounding-level difference (the engines' tolerances)
        tol = {"values": ENGINE_RTOL, "cost": ENGINE_RTOL, "jacobian": ENGINE_JACOBIAN_RTOL}.get(k, SHARDED_EXACT_RTOL)
        assert gap <= tol, (k, gap)


STATISTICAL = dataclasses.replace(SMALL, limits=dataclasses.replace(SMALL.limits, exceedance_probability=0.01))
"""SMALL with the statistical constraints, which its irregular rows take."""


def _tuner_outputs(engine: str | None = None):
    """What the search and the verification compute on SMALL at fixed gains, on the
    batch `engine` (None: the backend's)."""
    problem = dataclasses.replace(SMALL, search=dataclasses.replace(SMALL.search, engine=engine))
    tuner = TS.Tuner(problem, "ss3", "mtaps", {})
    x = tuner.x_of({"K": 256000.0, "B": 153600.0})
    values, parts, jac = tuner.value_and_jacobian(x)
    robust = tuner.robust(np.stack([x, x + np.log([4.0, 0.25])]))  # the exact law at two sets, one batch
    real, _ = TM.verify(problem, "ss3", "mtaps", tuner.gains_of(x), ideal=False)
    keys = ("reduction_pct", "tension_margin_N", "min_cable_ratio")  # continuous in the run (a settling time or a
    # share of time moves by whole samples of the metrics' grid)
    return {"values": values, "jacobian": jac, "cost": parts["cost"], "robust": robust,
            **{f"verify_{k}": real[k] for k in keys}}, tuner


def _one_device_outputs(engine: str | None) -> dict:
    """`_tuner_outputs(engine)` in this process, computed once for the tests that
    compare it (a file's tests share one worker: --dist loadfile). The backend's
    engine is asked for as None, SMALL's own setting: the engine is part of the
    compiled measures' static problem (`Problem.traced`), so that the programs are
    those the `rows` fixture compiled, where "map" named would compile them again
    (31 s of the two tests' 103 s alone, measured 2026-12-25)."""
    return _outputs_on(None if engine in (None, default_engine()) else engine)


@functools.cache
def _outputs_on(engine: str | None) -> dict:
    return _tuner_outputs(engine)[0]


ENGINE_RTOL = 1e-4
"""The tuner's values, Jacobian and verification on the two batch engines, relative to
max(1, |value|): the same solves compiled apart, whose adaptive steps may part at a
rounding-level difference (tests/test_batch.py's `ENGINE_RTOL`)."""
ENGINE_JACOBIAN_RTOL = 0.03
"""The same for the refinement's Jacobian, whose tangents are held to
`measures.TANGENT_RTOL` (1e-4) rather than the state's rtol: on SMALL at these
gains the objective's derivative in K is 7.884 on independent solves and 7.937
vmapped against 7.852 at rtol 1e-10 (measured 2026-12-25, 0.7 % apart). Plain
forward mode through the solver, which left the tangents' error uncontrolled, was
7.30 and 6.94 (2026-12-24), 7 % and 12 % off."""


def test_statistical_constraints_are_the_hosts_and_bound_the_probability():
    """The traced statistical constraints (`statistical_excess` on JAX arrays, a smooth
    maximum over the lines) are the host's (NumPy, an exact maximum) within the smooth
    maximum's width; a constraint met (excess <= 0) has its probability over the
    exposure within the target, and one over exceeds it; regular rows keep the
    deterministic constraints."""
    rng = np.random.default_rng(5)
    lim = STATISTICAL.limits
    for scale in (0.05, 0.2, 0.5):
        stats = np.zeros((12, TM.STAT_CHANNELS, 5))
        stats[:, :, 0] = rng.normal(0.0, 0.01, (12, TM.STAT_CHANNELS)) + np.r_[np.zeros(4), 0.1, 0.1, 1.0]
        sd = scale * rng.uniform(0.5, 1.5, (12, TM.STAT_CHANNELS)) * np.r_[np.ones(6), 0.3]
        stats[:, :, 1], stats[:, :, 3], stats[:, :, 4] = sd**2, 3 * sd**4, (0.8 * sd) ** 2
        host = TM.statistical_excess(stats, lim, True)
        traced = np.asarray(jax.jit(lambda s: TM.statistical_excess(s, lim, jnp.asarray(True)))(jnp.asarray(stats)))
        assert np.all(traced >= host - 1e-12) and np.all(traced - host <= TM.SMOOTH_MAX_WIDTH * np.log(4) + 1e-12)
        p = TM._probabilities(stats, lim, 1.0 - lim.headroom)
        for k in (0, 2):  # lines (a union bound) and the cable
            if host[k] < -1e-6:
                assert p[k] <= lim.exceedance_probability
            elif host[k] > 1e-6 and k == 2:
                assert p[k] > lim.exceedance_probability
    assert STATISTICAL.statistical("ss3-irregular") and not STATISTICAL.statistical("ss3")
    assert STATISTICAL.traced_for("ss3").limits.exceedance_probability is None
    with pytest.raises(TP.ParameterError, match="limits.exceedance_probability"):
        TP.Problem(limits=TP.Limits(exceedance_probability=2.0))


def test_the_tuner_s_engines_agree():
    """`search.engine = "map"` (independent solves) computes what the vmapped tuner
    does, to the solver's tolerance: the refinement's values and Jacobian, the
    members' costs, the exact law's values of two gain sets (on independent solves
    one batch of both sets' runs) and the verification's metrics. The compiled
    measures take the engine from `Problem.traced`, which must keep it."""
    assert dataclasses.replace(SMALL, search=TP.Search(engine="map")).traced.search.engine == "map"
    by = {e: _one_device_outputs(e) for e in ("map", "vmap")}
    assert set(by["map"]) == set(by["vmap"])
    for k, v in by["vmap"].items():
        a, b = np.asarray(by["map"][k], float), np.asarray(v, float)
        assert a.shape == b.shape and np.array_equal(np.isfinite(a), np.isfinite(b)), k
        f = np.isfinite(b)
        gap = float(np.max(np.abs(a[f] - b[f]) / np.maximum(1.0, np.abs(b[f])), initial=0.0))
        tol = {"jacobian": ENGINE_JACOBIAN_RTOL, "values": ENGINE_RTOL, "cost": ENGINE_RTOL}.get(k, SHARDED_EXACT_RTOL)
        assert gap <= tol, (k, gap)  # the exact law's values and metrics: SHARDED_EXACT_RTOL's kinks
    with pytest.raises(TP.ParameterError, match=r"search.engine = .pmap.; choose from map, vmap"):
        TP.Problem(search=TP.Search(engine="pmap"))


def test_tuning_notebook(tmp_path, monkeypatch):
    results = (
        "{'screened': len(xs), 'screen': SCREEN, 'history': state.history, 'best': state.best,"
        " 'violations': violations, 'kept': kept, 'points': points, 'row': nominal,"
        " 'committed': committed is not None, 'span': list(problem.search.span)}"
    )
    nb, out = nbrun.execute("01_tune_full_scale.ipynb", tmp_path, monkeypatch, results, default="float")
    assert out["screened"] == out["screen"] + 1  # the preset's gains first
    hist = out["history"]
    assert 1 <= len(hist) <= int(nbrun.setting("01_tune_full_scale.ipynb", "MTAPS_NB_TUNE_ITERATIONS"))
    if out["best"] is not None:  # the kept iterate is the refinement's best feasible one
        feasible = [h["objective"] for h in hist if h["feasible"]]
        assert out["best"]["objective"] == min(feasible)
    assert set(out["violations"]) == {"diverged", "band", "operator", "slack"}
    assert all(v > 0 and math.isfinite(v) for v in out["kept"].values())
    assert [p["weight"] for p in out["points"]] == [0.0, 0.25, 1.0, 4.0]
    assert all(math.isfinite(p["reduction_mean_pct"]) and math.isfinite(p["line_swing_pct"]) for p in out["points"])
    assert math.isfinite(out["row"]["reduction_mean_pct"])
    assert out["committed"]  # the packaged table, read from any folder
    text = nbrun.text(nb)
    for heading in ("screened", "iterations in", "violations per constraint", "Pareto points", "mtaps (this run)"):
        assert heading in text, heading
    assert nbrun.images(nb) >= 4  # the screen, the convergence, the verification and the Pareto front


_GOOD_SCREEN = {"x": [[0.0, 0.0]], "values": [[1.0, -1.0, -1.0, -1.0]], "score": [1.0], "order": [0]}


@pytest.mark.parametrize("content, match", [
    ("", "cannot be read"),
    ("{not json", "cannot be read"),
    ("[]", "the document must be a JSON object"),
    ('{"digest": "digest", "rows": {}, "current": null}', "rows must be a list"),
    ('{"digest": "digest", "rows": [{"m2": "x", "sea": "ss3", "kind": "mtaps"}], "current": null}',
     r"rows\[0\] must be a finished row"),
    ('{"digest": "digest", "rows": [], "current": {"key": [600.0, "ss3"]}}', r"current.key must be \[m2, sea, kind\]"),
    ('{"digest": "digest", "rows": [], "current": {"key": [600.0, "ss3", "mtaps"], "screen": {"x": [[0, 0]], '
     '"values": [], "score": [1.0], "order": [3]}}}', "current.screen must be lists of one length"),
    ('{"digest": "digest", "rows": [], "current": {"key": [600.0, "ss3", "mtaps"], "screen": null, "starts": [5]}}',
     "current.starts must be a list of saved refinements"),
])
def test_a_damaged_checkpoint_is_refused_by_name(tmp_path, content, match):
    """`--resume` on a damaged `state.json` (empty, not JSON, another shape, a row or
    the current row's screen malformed): one `ParameterError` naming the field and the
    way out, never a traceback."""
    (tmp_path / "state.json").write_text(content)
    with pytest.raises(TP.ParameterError, match=match) as err:
        gt.Checkpoint(tmp_path, "digest").load()
    assert "rerun without --resume" in str(err.value)


def test_a_checkpoint_that_is_a_folder_or_holds_a_malformed_refinement_is_refused(tmp_path):
    (tmp_path / "state.json").mkdir()
    with pytest.raises(TP.ParameterError, match="cannot be read"):
        gt.Checkpoint(tmp_path, "digest").load()

    class _Tuner:  # `Tuner.resume` without the robust batch
        def resume(self, doc):
            return TS.RefineState.from_json(doc, optax.adam(0.1))

    ok = gt.Checkpoint(tmp_path / "b", "digest")
    with pytest.raises(TP.ParameterError, match=r"a refinement saved in .* is malformed \(KeyError"):
        ok.resume(_Tuner(), {"x": [0.0, 0.0]})


def test_a_row_s_last_line_says_what_its_percentages_are():
    from mtaps_jax.tuning.table import done_line

    line = done_line(49.0, {"reduction_mean_pct": 95.64}, {"worst_reduction_mean_pct": 95.81,
                                                             "worst_transient_settling_s": 3.456}, 256, "")
    assert line == ("done in 49 s: sway amplitude reduced against the same run without control (the mean over "
                    "those of theta1, psi1, theta2, psi2 the sea drives) by 95.6 % on the nominal run (the preset's "
                    "values, one sea phase), by at least 95.8 % on each of the 256 verification members; settling within 3.46 s on every "
                    "member; every constraint met")


def test_a_row_starts_from_the_warm_starts_it_is_given(rows):
    """`tune_rows(warm=...)`, as a sea-state schedule's cells use it
    (`tuning.schedule.warm_starts`, its own tests in tests/test_schedule.py): the second
    row (a 10 % heavier payload) starts its first refinement from the first row's gains,
    screened beside the Latin hypercube, and the first row, given none, from its screen.
    On SMALL's compiled programs (the `rows` fixture's: the mass is no shape)."""
    seen = []

    def warm(key, done):
        seen.append([{"K": r["K"], "B": r["B"]} for r in done.values()])
        return seen[-1]

    m2 = float(TP.preset("full-scale").bodies.m2)
    two = gt.tune_rows(SMALL, ["ss3"], ["mtaps"], [m2, 1.1 * m2], warm=warm, operators_row=False)
    assert seen == [[], [{"K": two[0]["K"], "B": two[0]["B"]}]]
    assert two[1]["starts"][0]["screen_index"] == 1  # the warm start: screened first after the preset's gains
    assert two[0]["K"] == rows[0]["K"] and two[0]["B"] == rows[0]["B"]  # no warm start: the row as tune makes it
