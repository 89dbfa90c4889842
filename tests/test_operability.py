"""Operability (analysis.operability) against independent facts: the Hermite model's
crossings against counted crossings of a process built non-Gaussian, the runs' pooled
moments against the moments of their concatenation, the limit's bisection against
limits known in closed form, the steepness envelope against DNV-RP-C205's numbers,
the time-domain estimate against counted crossings of the model's line demands on
unseen realisations, and a CI-sized chart through the command line."""

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.analysis import operability as O
from mtaps_jax.analysis import spectral as S
from mtaps_jax.analysis.batch import BATCH_SOLVER
from mtaps_jax.model.params import PARAMETERS
from mtaps_jax.sea import scatter as SC
from mtaps_jax.sea.waves import G, Jonswap, realise, steepness_limit
from mtaps_jax.tuning import schedule as SCH

RATE_RTOL = 0.15
"""Counted against estimated crossing rates at levels with at least 50 counts: the
counts' own 95 % interval (50 to a few hundred crossings: 10 % to 28 %, taken over
several levels together) and the realisations' spread."""
HERMITE_OVER = 0.30
"""How far the Hermite rate may lie above the counted one: Winterstein's moment fit of
h4 (from the sampled kurtosis) over-estimates the tail of a process built with a
known h4, by 8 to 18 % at 3 to 3.5 standard deviations here (measured 2026-12-24):
on the safe side."""
GAUSSIAN_MISS = 1.5
"""The Gaussian Rice rate on a heavy-tailed process misses the counted crossings at
3.5 standard deviations by more than this factor (the Hermite correction's reason)."""


def _gaussian_series(seeds, ts, spectrum):
    """Unit-variance Gaussian processes: a JONSWAP realisation per seed, normalised."""
    out = []
    for seed in seeds:
        h = realise(spectrum, seed, 512)
        x = np.sum(h.amplitude[:, None] * np.cos(h.omega[:, None] * ts[None, :] + h.phase[:, None]), axis=0)
        out.append(x / math.sqrt(h.variance))
    return np.stack(out)


def _stats(x, dt):
    """`analysis.operability.MOMENTS` of each row of x (one output per run)."""
    rate = np.gradient(x, dt, axis=-1)
    mean = x.mean(-1)
    d = x - mean[:, None]
    r = rate - rate.mean(-1)[:, None]
    s = np.stack([mean, (d**2).mean(-1), (d**3).mean(-1), (d**4).mean(-1), (r**2).mean(-1)], axis=-1)
    return s[:, None, :]  # (runs, 1 output, 5)


def test_hermite_level_is_the_identity_for_a_gaussian_and_inverts_the_model():
    z = np.linspace(-3.0, 5.0, 17)
    assert np.array_equal(S.hermite_level(z, 0.0, 0.0), z)
    for a3, a4 in ((0.3, 0.5), (-0.3, 0.5), (0.5, 0.0), (0.0, 2.0)):
        u = S.hermite_level(z[z > -1], a3, a4)
        h3, h4, k = S.hermite_coefficients(a3, a4)
        back = k * (u + h3 * (u**2 - 1) + h4 * (u**3 - 3 * u))
        np.testing.assert_allclose(back, z[z > -1], atol=1e-12)
    # a negative skewness without kurtosis bounds the process: a level beyond is never crossed
    assert S.hermite_level(np.array([10.0]), -0.5, 0.0)[0] == np.inf


@pytest.mark.parametrize("h3, h4", [(0.0, 0.0), (0.08, 0.04)], ids=["gaussian", "heavy-tailed"])
def test_the_hermite_rate_against_counted_crossings(h3, h4):
    """A process built as the Hermite model of a Gaussian one, 60 realisations of
    600 s: its sampled moments' crossing rate (`pooled`, `upcrossing_rate`) against
    its counted upcrossings at every level with 50 or more (above them by at most
    HERMITE_OVER where the tail is heavy); for the heavy-tailed one, the Gaussian
    rate (its own mean and variance) misses by more than GAUSSIAN_MISS."""
    ts = np.arange(0.0, 600.0, 0.1)
    u = _gaussian_series(range(60), ts, Jonswap(1.0, 8.0))
    x = u + h3 * (u**2 - 1) + h4 * (u**3 - 3 * u)
    mo = O.pooled(_stats(x, 0.1))
    sd = float(np.sqrt(mo.m0[0]))
    checked = 0
    for k in (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0):
        level = float(mo.mean[0]) + k * sd
        counted = int(S.counted_upcrossings(x, level).sum())
        if counted < 50:
            continue
        checked += 1
        rate = float(S.upcrossing_rate(mo, np.array([level]))[0]) * x.size * 0.1
        assert 1 - RATE_RTOL < rate / counted < 1 + (HERMITE_OVER if h4 else RATE_RTOL), (k, counted, rate)
    assert checked >= 4
    if h4:
        gauss = S.Moments(mo.mean, mo.m0, mo.m2, mo.m4)
        level = float(mo.mean[0]) + 3.5 * sd
        counted = int(S.counted_upcrossings(x, level).sum())
        assert counted / (float(S.upcrossing_rate(gauss, np.array([level]))[0]) * x.size * 0.1) > GAUSSIAN_MISS


def test_pooled_moments_are_those_of_the_concatenated_runs():
    rng = np.random.default_rng(3)
    x = np.stack([rng.normal(0.5, 1.0, 4000) ** 3, rng.normal(-0.2, 2.0, 4000) ** 3 + 1.0])
    mo = O.pooled(_stats(x, 0.1))
    allx = x.ravel()
    d = allx - allx.mean()
    np.testing.assert_allclose(mo.mean[0], allx.mean(), rtol=1e-12)
    np.testing.assert_allclose(mo.m0[0], (d**2).mean(), rtol=1e-12)
    np.testing.assert_allclose(mo.skewness[0], (d**3).mean() / (d**2).mean() ** 1.5, rtol=1e-10)
    np.testing.assert_allclose(mo.excess_kurtosis[0], (d**4).mean() / (d**2).mean() ** 2 - 3, rtol=1e-10)


def test_steepness_envelope_is_dnv_s_and_froude_invariant():
    np.testing.assert_allclose(steepness_limit(8.0), G * 64.0 / (2 * math.pi * 15.0), rtol=1e-12)
    np.testing.assert_allclose(steepness_limit(15.0), G * 225.0 / (2 * math.pi * 25.0), rtol=1e-12)
    np.testing.assert_allclose(steepness_limit(20.0), G * 400.0 / (2 * math.pi * 25.0), rtol=1e-12)
    tp = np.array([6.0, 10.0, 12.0, 16.0])
    np.testing.assert_allclose(steepness_limit(tp / 2.0, 4.0), steepness_limit(tp) / 4.0, rtol=1e-12)
    with pytest.raises(m.ParameterError, match="peak period"):
        steepness_limit(-1.0)


# ---- the limit against known limits ------------------------------------------------------

T, NU0 = 1800.0, 0.125  # s, 1/s: the synthetic outputs' exposure and mean-level crossing rate
OMEGA = 2 * math.pi * NU0


def _synthetic(c_sway, c_line, shape=lambda hs: hs):
    """An `evaluate` for `cell_limit` whose seed s has the first angle's standard
    deviation c_sway[s] shape(Hs) rad and line F's demand's c_line[s] shape(Hs) N,
    Gaussian, crossing their mean NU0 times a second."""
    def evaluate(seed_index, hs):
        out = np.zeros((len(hs), len(S.OUTPUTS), 5))
        for k, (s, h) in enumerate(zip(seed_index, hs)):
            for i, c in ((7, c_sway[s]), (0, c_line[s])):
                var = (c * shape(h)) ** 2
                out[k, i, 1], out[k, i, 3], out[k, i, 4] = var, 3 * var**2, OMEGA**2 * var
        return out, np.zeros(len(hs), dtype=int)
    return evaluate


LEVELS = O.Levels(lines=np.full(4, 100.0), operators=np.full(2, 50.0), slack=-1.0)


def _resolution(envelope, limit, steps=O.BISECTIONS):
    """The bisection's resolution at `limit`: its scan bracket's width over 2^steps."""
    h = np.concatenate([[0.0], O.scan_heights(envelope)])
    k = int(np.searchsorted(h, limit, side="right"))
    return (h[min(k, len(h) - 1)] - h[k - 1]) / 2**steps


def test_bisection_finds_a_known_sway_limit_and_its_interval():
    """Each seed's limit is the Gaussian one of its own standard deviation; the pooled
    seeds' lies among them, inside the interval, and is exact where the seeds agree."""
    crit = O.Criteria(exposure_s=T, sway_limit_deg=1.2)
    k = math.sqrt(2 * math.log(2 * NU0 * T))  # a two-sided level crossed once in T
    c = np.radians([0.30, 0.32, 0.34, 0.36])  # rad per m of Hs, per seed
    res = O.cell_limit(_synthetic(c, np.zeros(4)), 4, 8.0, LEVELS, crit)
    per_seed = math.radians(1.2) / (c * k)
    assert res.criterion == "sway" and res.monotone
    assert np.all(per_seed - np.array(res.per_seed) >= 0)
    assert all(e - r <= _resolution(8.0, e) * (1 + 1e-9) for e, r in zip(per_seed, res.per_seed))
    assert min(res.per_seed) <= res.hs_limit <= max(res.per_seed)
    assert res.ci[0] < res.hs_limit < res.ci[1]
    assert res.at_limit["values"]["sway"] <= 1.2
    same = O.cell_limit(_synthetic(np.full(2, c[1]), np.zeros(2)), 2, 8.0, LEVELS, crit)
    assert 0 <= per_seed[1] - same.hs_limit <= _resolution(8.0, per_seed[1]) * (1 + 1e-9)


def test_bisection_finds_a_known_line_limit():
    crit = O.Criteria(exposure_s=T, exceedance_probability=0.01)
    d = np.full(3, 20.0)  # N per m of Hs
    res = O.cell_limit(_synthetic(np.zeros(3), d), 3, 8.0, LEVELS, crit)
    exact = 100.0 / (20.0 * math.sqrt(2 * math.log(NU0 * T / -math.log1p(-0.01))))
    assert res.criterion == "lines"
    assert 0 <= exact - res.hs_limit <= _resolution(8.0, exact) * (1 + 1e-9)
    assert res.at_limit["values"]["lines"] <= 0.01


def test_a_cell_operable_to_the_envelope_and_one_not_monotone():
    crit = O.Criteria(exposure_s=T)
    calm = O.cell_limit(_synthetic(np.full(2, 1e-6), np.zeros(2)), 2, 5.0, LEVELS, crit)
    assert calm.hs_limit == 5.0 and calm.criterion == O.STEEPNESS
    capped = O.cell_limit(_synthetic(np.full(2, 1e-6), np.zeros(2)), 2, 3.0, LEVELS, crit,
                          envelope_criterion=O.SCHEDULE)  # a gain schedule's top below the steepness's
    assert capped.hs_limit == 3.0 and capped.criterion == O.SCHEDULE
    none = O.cell_limit(lambda i, h: pytest.fail("no run below an empty envelope"), 2, 0.0, LEVELS, crit,
                        envelope_criterion=O.SCHEDULE)
    assert none.hs_limit == 0.0 and none.criterion == O.SCHEDULE
    # the sway grows to a peak at 2 m and falls away: fails at the scan's middle heights only
    bump = O.cell_limit(_synthetic(np.full(2, math.radians(0.5)), np.zeros(2),
                                   shape=lambda h: 2.0 * math.exp(-((h - 2.0) ** 2))), 2, 6.0, LEVELS, crit)
    assert not bump.monotone and bump.hs_limit < 2.0


def test_criteria_refuse_what_is_no_lift():
    with pytest.raises(m.ParameterError, match="exceedance_probability"):
        O.Criteria(exceedance_probability=2.0)
    with pytest.raises(m.ParameterError, match="exposure_s"):
        O.Criteria(exposure_s=-5.0)


# ---- the model ----------------------------------------------------------------------------

@pytest.mark.slow
def test_the_runs_moments_predict_counted_crossings_on_unseen_realisations():
    """The prototype under MTAPS in its scale's JONSWAP sea (Hs 0.25 m, Tp 4 s, heading
    60 deg): moments of 4 realisations of 600 s (`run_moments`, pooled, with the
    Hermite terms) against the upcrossings of each line's demand counted on 6 other
    realisations, at every level with 50 or more."""
    params = m.preset("prototype", sea="calm", control="mtaps")
    crit = O.Criteria(exposure_s=540.0)
    duration = crit.transient_s + crit.exposure_s
    rate = O.sampling_rate({"mtaps": params}, [4.0])
    ts = jnp.linspace(0.0, duration, int(duration * rate) + 1)
    start = int(round(crit.transient_s * rate))
    seas = O.unit_seas(4.0, 60.0, 10, duration, preset="prototype")
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[eqx.tree_at(lambda p: p.sea, params, s) for s in seas])
    stats, status = O._batch_moments(batch, jnp.full(10, 0.25), ts, BATCH_SOLVER, start, "map", None)
    assert np.all(np.asarray(status) == 0)
    mo = O.pooled(np.asarray(stats)[:4])
    demands = jax.jit(lambda p: O.outputs(p, m.simulate(p, ts, solver=BATCH_SOLVER, throw=False))[0][:, :4])
    series = [np.asarray(demands(O._scaled(jax.tree_util.tree_map(lambda x: x[k], batch), 0.25)))[start:].T
              for k in range(4, 10)]
    x = np.concatenate(series, axis=1)
    seconds = sum(s.shape[1] for s in series) / rate
    checked = 0
    for level_sd in (0.5, 1.0, 1.5, 2.0, 2.5):
        level = mo.mean + level_sd * np.sqrt(mo.m0)
        for i in range(4):
            n = int(S.counted_upcrossings(x[i], level[i]))
            if n < 50:
                continue
            est = float(S.upcrossing_rate(mo, level)[i]) * seconds
            assert abs(est / n - 1) < RATE_RTOL, (level_sd, i, n, est)
            checked += 1
    assert checked >= 12


def test_the_linear_loop_s_moments_scale_with_the_wave_height():
    """`spectral.scaled` of a sea's moments is the moments of the sea at that height."""
    from mtaps_jax.sea import states

    params = m.preset("prototype", sea="calm", control="mtaps")
    loop = S.linearise(params)
    sea = states.parse_sea("jonswap:Hs=0.1;Tp=4;heading=60", "prototype")
    unit = S.moments(loop, sea)
    big = S.moments(loop, states.parse_sea("jonswap:Hs=0.35;Tp=4;heading=60", "prototype"))
    got = S.scaled(loop, unit, 3.5)
    for a, b in ((got.m0, big.m0), (got.m2, big.m2), (got.mean, big.mean)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


SAME_GAINS_RTOL = 2.0**-O.BISECTIONS
"""A chart whose gains a schedule sets run by run, to the values the control holds, gives
its limit within one halving of the bracket: the gains' round trip through edge units
may move a run by a rounding, which can flip one halving's verdict at the most."""


@pytest.mark.slow
def test_a_ci_sized_chart_through_the_command_line(tmp_path):
    """`mtaps operability` on the prototype, one cell per control, 2 seeds of 2 min:
    the three files, the JSON's criteria, and the MTAPS's limit above no control's."""
    out = tmp_path / "op"
    from mtaps_jax.cli import main

    scatter = tmp_path / "site.csv"  # full scale: Tp 10 s is the chart's 5 s at 1:4, Tp 12 s lies outside it
    scatter.write_text("hs_m,tp=10,tp=12\n1,30,10\n2,30,10\n3,10,10\n")
    code = main(["operability", "--control", "none,mtaps", "--tp", "5", "--heading", "120", "--seeds", "2",
                 "--exposure", "120", "--quiet", "--out", str(out), "--scatter", str(scatter)])
    assert code == 0
    doc = json.loads((tmp_path / "op.json").read_text())
    site = SC.froude(SC.read_scatter(scatter), 4.0)
    for w in doc["workability"]["cells"]:  # the chart's own limit on the site's sea states, Froude-scaled
        (cell,) = [c for c in doc["cells"] if c["control"] == w["control"]]
        assert (w["workability"], w["uncovered"]) == pytest.approx(SC.workability(site, [5.0], [cell["hs_limit_m"]]))
        assert w["uncovered"] == pytest.approx(0.3)
    assert doc["exposure_s"] == 120.0 and doc["exceedance_probability"] == 0.01 and doc["sway_limit_deg"] == 1.2
    rows = {r["control"]: r for r in doc["cells"]}
    assert rows["mtaps"]["hs_limit_m"] > 2 * rows["none"]["hs_limit_m"] > 0
    assert all(r["linear_agrees"] is True and r["hs_limit_linear_m"] > 0 for r in rows.values())
    header = (tmp_path / "op.csv").read_text().splitlines()[0].split(",")
    assert header[:8] == ["control", "tp_s", "heading_deg", "hs_limit_m", "hs_limit_ci_m", "hs_limit_lo_m",
                          "hs_limit_hi_m", "limiting_criterion"]
    assert (tmp_path / "op.png").read_bytes()[:4] == b"\x89PNG"
    # `--gains` with a sea-state schedule (`tuning.schedule`) giving the preset's own gains in every cell: the
    # same runs, so the same limit, where its top lies above the limit; capped at its top where it lies below
    limit = rows["mtaps"]["hs_limit_m"]
    p = m.preset("prototype", sea="calm", control="mtaps")
    gains = {g: float(PARAMETERS[g].to_edge(float(PARAMETERS[g].get(p)))) for g in ("K", "B", "Ki", "Ko")}
    for top, expect in ((2 * limit, None), (0.5 * limit, "schedule")):
        grid = SCH.SeaGrid((0.25 * limit, top), (5.0,), (120.0,))
        sched = {"preset": "prototype", "schedule": grid.to_json(), "rows": [
            {"kind": kind, "control": kind, "sea": grid.spec(*node), "m2": float(p.bodies.m2), **gains,
             "winch_tau_s": float(p.taglines.winch_tau), "winch_rate_N_per_s": float(p.taglines.winch_rate),
             "violated": "", "violations": {}} for node in grid.nodes() for kind in SCH.KINDS]}
        (tmp_path / "schedule.json").write_text(json.dumps(sched))
        assert main(["operability", "--control", "mtaps", "--tp", "5", "--heading", "120", "--seeds", "2",
                     "--exposure", "120", "--quiet", "--gains", str(tmp_path / "schedule.json"), "--out",
                     str(tmp_path / "scheduled"), "--force"]) == 0
        (cell,) = json.loads((tmp_path / "scheduled.json").read_text())["cells"]
        if expect is None:
            assert cell["hs_limit_m"] == pytest.approx(limit, rel=SAME_GAINS_RTOL)
            assert cell["limiting_criterion"] == rows["mtaps"]["limiting_criterion"]
        else:
            assert cell["hs_limit_m"] == round(top, 4) and cell["limiting_criterion"] == expect
        assert cell["gains_at_limit"] == pytest.approx({g: gains[g] for g in ("K", "B")}, rel=1e-12)


# ---- the levels the tuner's statistical constraints take -----------------------------------

@pytest.mark.parametrize("skew, kurt", [(0.0, 0.0), (0.4, 1.2), (-0.3, 0.6)])
def test_the_level_for_a_rate_inverts_the_crossing_rate(skew, kurt):
    """`hermite_level_for_rate` gives the level whose Hermite crossing rate
    (`upcrossing_rate`) is the rate asked, up and down, in NumPy and traced in JAX
    alike; and its derivatives are finite where an output has no variance."""
    mean, m0, m2 = np.array([0.3]), np.array([0.04]), np.array([0.04 * 1.1**2])
    mo = S.Moments(mean, m0, m2, np.full(1, np.nan), np.full(1, skew), np.full(1, kurt))
    for rate in (1e-3, 1e-5, 1e-7):
        for down in (False, True):
            a = S.hermite_level_for_rate(mean, m0, m2, np.full(1, skew), np.full(1, kurt), rate, down=down)
            np.testing.assert_allclose(S.upcrossing_rate(mo, a, down=down), rate, rtol=1e-8)
            b = jax.jit(lambda x: S.hermite_level_for_rate(x[0], x[1], x[2], x[3], x[4], rate, down=down))(
                jnp.array([0.3, 0.04, 0.04 * 1.1**2, skew, kurt]))
            np.testing.assert_allclose(b, a[0], rtol=1e-12)
    g = jax.grad(lambda x: S.hermite_level_for_rate(x[0], x[1], x[2], x[3], x[4], 1e-5))(jnp.zeros(5))
    assert np.all(np.isfinite(np.asarray(g)))
