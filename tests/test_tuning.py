"""Gain tuning (`_tuning`, `_gain_table`): on a small problem (4 members, a 10 s
horizon, a few iterations), the returned gains meet every constraint on the exact law
and improve on where the refinement started; the augmented Lagrangian drives an
infeasible start to feasibility; the smooth measures' forward-mode Jacobian matches
central differences; the verification members are new; an interrupted tune resumes
to the same rows."""

import dataclasses

import numpy as np
import pytest

from mtaps_jax import _gain_table as gt
from mtaps_jax import _tuning as T

JACOBIAN_RTOL = 1e-3
"""Forward-mode Jacobian against central differences, both through solves at
`JACOBIAN_SOLVE_RTOL`: measured 6e-5 (relative, floored at 1e-3), where the
differences' truncation (FD_STEP^2 f'''/6) and the solves' noise (rtol |f| / FD_STEP,
1e-6 relative) both lie. At the tuning's own rtol 1e-6 the differences' noise alone is
rtol |f| / FD_STEP ~ 0.1 of an objective near 13, and the measured gap 0.04: the
adaptive steps' accept/reject pattern shifts with the gains, which differences see
and the tangent (of the discrete solve) does not."""
JACOBIAN_SOLVE_RTOL = 1e-10
FD_STEP = 1e-4

SMALL = T.Problem(
    preset="full-scale", duration=10.0, verify_duration=10.0, phases=2, draws=2, verify_members=4,
    search=T.Search(screen=8, screen_members=2, starts=1, iterations=4, rounds=2),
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
    tuner = T.Tuner(SMALL, "ss3", "mtaps", {})
    start, tuned = tuner.robust(np.stack([np.zeros(2), tuner.x_of(r)]))
    assert tuned[0] < start[0]
    for key in ("K", "B", "reduction_mean_pct", "worst_reduction_mean_pct"):
        assert r[key] is not None and np.isfinite(r[key]), key
    # a 10 s horizon may end before the initial sway settles: then None, never NaN or inf
    assert r["transient_settling_s"] is None or 0 <= r["transient_settling_s"] <= SMALL.duration


def test_an_infeasible_start_is_driven_to_feasibility():
    """With 40 % of each band kept free, K = B = 120,000 (stable with the winch)
    asks the lines for more than the band allows in positioning (the constraint's
    measure is positive on the exact law); the refinement ends feasible on the
    smooth measures and on the exact law."""
    problem = dataclasses.replace(
        SMALL, limits=dataclasses.replace(SMALL.limits, headroom=0.4),
        search=dataclasses.replace(SMALL.search, iterations=24, rounds=4, learning_rate=0.3, penalty=1e3))
    # rho 1e3: this band's measure moves 0.05 per unit of log-gain against the objective's 7 (the sway of
    # a 10 s run, far from its target), so the default rho 100 needs more rounds than the test runs
    tuner = T.Tuner(problem, "ss3", "mtaps", {})
    x0 = tuner.x_of({"K": 1.2e5, "B": 1.2e5})
    v0 = tuner.robust(x0)[0]
    assert v0[1] > 0, "the start must be infeasible for this test to mean anything"
    state = tuner.refine(x0)
    assert state.history[0]["constraints"][0] > 0
    assert state.best is not None, [h["constraints"] for h in state.history]
    exact = tuner.robust(np.asarray(state.best["x"]))[0]
    assert np.all(exact[1:] <= 0)


def test_the_forward_mode_jacobian_matches_central_differences():
    tuner = T.Tuner(SMALL, "ss3", "mtaps", {})
    tuner.fwd = dataclasses.replace(tuner.fwd, rtol=JACOBIAN_SOLVE_RTOL, atol=1e-2 * JACOBIAN_SOLVE_RTOL)
    x = tuner.x_of({"K": 1.2e5, "B": 6e4})
    values, _, jac = tuner.value_and_jacobian(x)
    for k in range(2):
        e = np.zeros(2)
        e[k] = FD_STEP
        fd = (tuner.value_and_jacobian(x + e)[0] - tuner.value_and_jacobian(x - e)[0]) / (2 * FD_STEP)
        scale = np.maximum(np.abs(fd), 1e-3)
        np.testing.assert_array_less(np.abs(jac[:, k] - fd) / scale, JACOBIAN_RTOL)


def test_members_are_seeded_and_the_verification_members_are_new():
    base = T.nominal(SMALL, "ss3", "mtaps")
    a = T.members(base, SMALL, 4, 0)
    b = T.members(base, SMALL, 4, 0)
    v = T.members(base, SMALL, 4, 1)
    assert np.array_equal(np.asarray(a.sea.phase), np.asarray(b.sea.phase))
    assert np.array_equal(np.asarray(a.bodies.m2), np.asarray(b.bodies.m2))
    assert not np.any(np.isclose(np.asarray(a.bodies.m2)[:, None], np.asarray(v.bodies.m2)[None]))
    m2 = np.asarray(a.bodies.m2) / float(base.bodies.m2)
    assert np.all(np.abs(m2 - 1) <= 0.2) and np.ptp(m2) > 0.05
    # the tuning batch is phases x draws: each phase with every draw
    assert np.array_equal(np.asarray(a.sea.phase)[0], np.asarray(a.sea.phase)[1])


class _Stop(Exception):
    pass


def test_an_interrupted_tune_resumes_to_the_same_rows(rows, tmp_path):
    seen = []

    def report(text):
        seen.append(text)
        if "iteration 2/" in text:
            raise _Stop

    cp = gt.Checkpoint(tmp_path, "digest")
    with pytest.raises(_Stop):
        gt.tune_rows(SMALL, ["ss3"], ["mtaps"], checkpoint=cp, report=report)
    resumed = gt.Checkpoint(tmp_path, "digest")
    assert resumed.load() and resumed.state["current"]["starts"]
    again = gt.tune_rows(SMALL, ["ss3"], ["mtaps"], checkpoint=resumed)
    for key in ("K", "B", "reduction_mean_pct", "worst_reduction_mean_pct", "worst_headroom_N", "history"):
        assert again[0][key] == rows[0][key], key
    with pytest.raises(T.ParameterError, match="another configuration"):
        gt.Checkpoint(tmp_path, "other").load()


def test_the_table_files_are_written_from_the_rows(rows):
    """The CSV, Markdown and strict JSON of a table, and its convergence plot."""
    import json

    from mtaps_jax.commands._common import dumps

    csv = gt.table_csv(rows)
    assert csv.splitlines()[0].split(",")[:10] == ["preset", "control", "kind", "sea", "m2", "sbp_length",
                                                   "K", "B", "Ki", "Ko"]
    assert len(csv.splitlines()) == 2
    doc = {"preset": "full-scale", "winch_tau_s": 0.2, "winch_rate_N_per_s": 4709.0, "members": 4,
           "verify_members": 4, "verify_duration_s": 10.0, "risk": "mean", "seed": 0}
    md = gt.table_markdown(rows, doc)
    assert "| ss3 | mtaps | mtaps |" in md and "tau 0.5 s" in md
    assert json.loads(dumps({"rows": rows}))["rows"][0]["K"] == rows[0]["K"]
    assert gt.convergence_png(rows)[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", ["full-scale", "prototype"])
def test_the_committed_configurations_are_valid(name):
    from pathlib import Path

    from mtaps_jax.commands import parse, tune

    path = Path(__file__).resolve().parent.parent / "tuning" / f"{name}.toml"
    args = parse(["tune", "--config", str(path), "--out", "unused"])
    problem, seas, controls, masses, targets = tune.problem_from(tune.read_config(args.config), args)
    tune.check_problem(problem, seas, controls, masses)
    assert problem.preset == name and problem.phases * problem.draws == 64 and problem.verify_members == 256
    assert targets


def test_a_diverged_run_stops_and_counts_as_violating():
    """The preset's gains with the tuning winch diverge (docs/tuning.md, "Winch"): the
    solve stops at `STOP_DEG` with non-finite samples after it, in fewer steps, an
    error under `throw=True`; in the measures such a member costs `DIVERGED_COST`
    and violates the constraints."""
    import jax.numpy as jnp

    import mtaps_jax as m

    base = T.nominal(SMALL, "ss3", "mtaps")
    ts = jnp.linspace(0.0, 60.0, 601)
    stop = m.SolverConfig(stop_deg=T.STOP_DEG)
    stopped = m.simulate(base, ts, solver=stop, throw=False)
    free = m.simulate(base, ts, throw=False)
    q = np.asarray(stopped.q)
    assert np.all(np.isfinite(q[0])) and not np.all(np.isfinite(q[-1]))
    assert np.nanmax(np.abs(np.degrees(np.asarray(free.q)))) > T.STOP_DEG  # it does diverge
    assert int(stopped.num_steps) < int(free.num_steps)
    with pytest.raises(Exception, match="non-finite"):
        m.simulate(base, ts, solver=stop).q.block_until_ready()
    batch = T.members(base, SMALL, 1, 0)
    both, y0 = T.scenarios(batch, SMALL)
    ref = T.reference(batch, ts, m.SolverConfig())
    values, parts = T.measures(both, y0, ts, stop, ref, SMALL)
    assert bool(parts["diverged"][0]) and float(values[0]) == T.DIVERGED_COST
    assert np.all(np.isfinite(np.asarray(values))) and float(values[1]) > 0


REPRODUCE_PCT = 1e-4  # % of reduction: a row's nominal figures and `mtaps simulate` solve alike but not in
# one batch (measured 3e-7 % on the full-scale ss3 row at 120 s); the settling time is read identically


def test_mtaps_simulate_reproduces_a_rows_nominal_figures(rows, capsys):
    import json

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
    import json

    doc = json.loads(fit_file.read_text())
    assert doc["preset"] == "prototype"
    with pytest.raises(T.ParameterError, match="the fit is of the prototype preset"):
        T.fit_draws(doc, "full-scale", str(fit_file))
    from mtaps_jax.commands import parse, tune

    args = parse(["tune", "--preset", "prototype", "--sea", "stewart-table2", "--from-fit", str(fit_file),
                  "--verify-members", str(FIT_DRAWS), "--out", "unused"])
    problem = tune.problem_from({}, args)[0]
    assert problem.fit.names == ("L1", "cable_damping")
    base = T.nominal(problem, "stewart-table2", "mtaps")
    est = {n: doc["estimates"][n]["value"] for n in problem.fit.names}
    assert float(base.bodies.L1) == pytest.approx(est["L1"], rel=1e-12)
    batch = T.members(base, problem, FIT_DRAWS, 1)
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


def test_the_pareto_sweep_trades_sway_for_effort(rows):
    """From a row's gains, a large effort weight refines towards less line swing than
    no effort weight does (the first Adam steps follow the objective's gradient, the
    effort's or the sway's and settling's); both points carry their figures, and the
    table's Pareto files are written from them."""
    problem = dataclasses.replace(SMALL, pareto=(0.0, 100.0),
                                  search=dataclasses.replace(SMALL.search, iterations=6))
    tuner = T.Tuner(problem, "ss3", "mtaps", {})
    x = tuner.x_of(rows[0])
    points = gt.pareto_points(problem, tuner, x, {}, gt.Checkpoint(None, ""), lambda text: None, 0.0)
    assert [p["effort_weight"] for p in points] == [0.0, 100.0]
    low, high = points
    assert high["line_swing_pct"] < low["line_swing_pct"]
    assert np.allclose(tuner.terms, T.term_weights(problem.weights))  # the row's weights are restored
    for p in points:
        assert all(p[k] is None or np.isfinite(p[k]) for k in gt.PARETO_FIGURES)
    table = [{**rows[0], "pareto": points}]
    assert len(gt.pareto_csv(table).splitlines()) == 3
    assert gt.pareto_png(table)[:8] == b"\x89PNG\r\n\x1a\n"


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
    base = T.nominal(problem, "ss3", "mtaps")
    b = base.bodies
    assert not base.rigid_clamp
    assert float(b.joint_stiffness) / (float(b.m2) * study.G * float(b.L2)) == pytest.approx(30.0, rel=1e-12)
    batch = T.members(base, problem, 4, 0)
    assert not batch.rigid_clamp and np.all(np.abs(np.asarray(batch.bodies.joint_stiffness) / float(b.joint_stiffness)
                                                   - 1) <= 0.2)
    assert T.nominal(dataclasses.replace(SMALL, overrides=study.kappa_overrides(None, SMALL)), "ss3",
                     "mtaps").rigid_clamp
    args = parse(["tune", "--set", "L1=2.5", "--set", "rigid_clamp=0", "--out", "unused"])
    p = tune.problem_from({"set": {"L1": 3.0}}, args)[0]  # the command line wins over the file
    assert dict(p.overrides) == {"L1": 2.5, "rigid_clamp": 0.0}
    assert float(T.nominal(p, "ss3", "mtaps").bodies.L1) == 2.5


def test_a_verification_over_a_constraint_backs_off(monkeypatch):
    """When verification finds members over the band, the row tightens the band by 1.5
    times the worst excess (plus the smooth maximum's width), refines again and
    verifies afresh: here the first verification is made to report every member 50 N
    over, the second is the real one."""
    calls = []
    real = gt.verify

    def verify(*args, **kw):
        m, ideal = real(*args, **kw)
        if not calls:
            m = {**m, "tension_margin_N": m["tension_margin_N"] * 0 - 50.0}
        calls.append(1)
        return m, ideal

    monkeypatch.setattr(gt, "verify", verify)
    (r,) = gt.tune_rows(SMALL, ["ss3"], ["mtaps"])
    tuner = T.Tuner(SMALL, "ss3", "mtaps", {})
    width = float(np.max(np.asarray(tuner.base.taglines.band[1] - tuner.base.taglines.band[0])))
    assert r["backoff_margins"]["band"] == pytest.approx(1.5 * 50.0 / width + T.SMOOTH_MAX_WIDTH, rel=1e-12)
    assert r["backoff_margins"]["operator"] == 0 and r["backoff_margins"]["slack"] == 0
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
    swing = T.line_swing(jnp.asarray(tension)[None], jnp.full((1, 4), width), 1.0)[0]
    want = np.sqrt(np.mean((amp / np.sqrt(2) / width) ** 2))
    assert float(swing) == pytest.approx(want, rel=SWING_RTOL)
    # a line held still swings by the floor only, with a finite tangent
    still = jnp.full((1, 50, 4), 800.0)
    assert float(T.line_swing(still, jnp.full((1, 4), width), 1.0)[0]) == pytest.approx(np.sqrt(T.SWING_FLOOR))
    g = jax.grad(lambda s: T.line_swing(still * s, jnp.full((1, 4), width), 1.0)[0])(1.0)
    assert np.isfinite(float(g))


def test_the_back_off_s_scaled_down_gains_command_less():
    """The back-off's fallback candidates (`BACKOFF_SHRINK`) rest on a weaker law
    commanding less: on an ss4 robust batch at gains whose band measure is positive,
    each scaled-down set's band measure is below the last."""
    tuner = T.Tuner(SMALL, "ss4", "mtaps", {})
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
    flat = [step(2.0, True)] + [step(2.0 * (1 - T.PATIENCE_RTOL / 2), True)] * 3
    assert not T.stalled(flat[:3], 3)
    assert T.stalled(flat, 3)
    assert not T.stalled([step(2.0, True)] + [step(1.0, False)] * 3, 3)
    assert not T.stalled([step(2.0, True)] + [step(1.0, False), step(1.9, True), step(1.0, False)], 3)
    assert T.stalled([step(2.0, True)] + [step(1.0, False), step(2.1, True), step(1.0, False)], 3)
    assert not T.stalled(flat, 0)  # patience 0: never
