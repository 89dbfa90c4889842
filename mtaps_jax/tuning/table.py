"""A tune's rows and its gain table: each row searched (`tuning.search.Tuner`), verified and
recorded; the table as CSV, Markdown and JSON; a checkpoint after every step.

Rows run in a fixed order, (m2, sea, then kind: mtaps, hmclm-operators, hmclm), since
an `hmclm-operators` row tunes the operators on top of its MTAPS row's K and B, and
the jointly tuned `hmclm` row starts from both as well as from its own screen. The
checkpoint (`Checkpoint`) holds every finished row and the current row's screen and
refinement states, so that a resumed tune finishes with the table an uninterrupted
one gives (the same seed, the same arithmetic)."""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from ..analysis import metrics as _metrics
from ..analysis.files import atomic_write
from ..model.params import set_param
from ..model.presets import initial_sway_deg, with_control
from ..model.presets import preset as make_preset
from ..model.simulate import simulate
from .files import PARETO_FIGURES, _f, gains_text, missed_targets
from .measures import CONSTRAINTS, judge, line_swing, steady_start, verify
from .problem import GAIN_NAMES, ROW_KINDS, TERMS, Problem, nominal
from .search import START_SEPARATION, Tuner, joined, next_start, no_margin, path

SCHEMA_VERSION = 1
WINCH_SWEEP_S = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
"""Full-scale winch lags (s; Froude-scaled for the prototype) at which each row's
nominal figures are recomputed with the row's gains: the reduction's sensitivity."""


def row_plan(seas, controls, masses, *, operators_row: bool = True):
    """The rows, in the order they run: (m2, sea, kind) for each mass, sea and the
    controls' row kinds (mtaps: one row; hmclm: the operators on the MTAPS row, whose
    row then runs as well, and all four gains together; without `operators_row`,
    only the latter, as a sea-state schedule's cells, `tuning.schedule`)."""
    for c in controls:
        if c not in ("mtaps", "hmclm"):
            raise ParameterError(f"control {c!r}: a tune tunes mtaps or hmclm (none has no gains)")
    kinds = ["mtaps"] if "mtaps" in controls or "hmclm" in controls else []
    if "hmclm" in controls:
        kinds += ["hmclm-operators", "hmclm"] if operators_row else ["hmclm"]
    return [(m2, sea, kind) for m2 in masses for sea in seas for kind in kinds]


SEARCH_VERSION = 4
"""Bumped when the objective's terms or the search's state change meaning (2: the
lines' tension swing as the effort, the scaled augmented Lagrangian; 3: the starts
kept apart and merged, `next_start`, whose saved states another version's picks
would misplace; 4: a refinement's saved state holds its constraints' margins), so that
`--resume` refuses a checkpoint whose values another version computed."""


def config_digest(doc: dict) -> str:
    """A tune's configuration (and `SEARCH_VERSION`) as 16 hex digits."""
    doc = {"config": doc, "search_version": SEARCH_VERSION}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


class Checkpoint:
    """A tune's state in `folder/state.json`, written atomically after each step."""

    def __init__(self, folder: Path | None, digest: str):
        self.folder, self.digest = folder, digest
        self.state = {"digest": digest, "rows": [], "current": None}

    def load(self) -> bool:
        assert self.folder is not None  # a tune that resumes has a folder
        path = self.folder / "state.json"
        if not path.exists():
            return False
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ParameterError(f"--resume: {path} cannot be read ({err}); {DAMAGED}") from None
        check_state(doc, path)
        if doc.get("digest") != self.digest:
            raise ParameterError(
                f"--resume: the checkpoint in {self.folder} is for another configuration or version of the tuner "
                f"(digest {doc.get('digest')}, this one {self.digest}); rerun with the same options or without --resume")
        self.state = doc
        return True

    def resume(self, tuner: Tuner, saved: dict):
        """`tuner.resume(saved)`: a refinement saved in this checkpoint, a damaged one
        refused by name."""
        try:
            return tuner.resume(saved)
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            where = self.folder / "state.json" if self.folder else "the checkpoint"
            raise ParameterError(f"--resume: a refinement saved in {where} is malformed ({type(err).__name__}: "
                                 f"{err}); {DAMAGED}") from None

    def save(self):
        if self.folder is None:
            return
        self.folder.mkdir(exist_ok=True)
        atomic_write(self.folder / "state.json", json.dumps(self.state) + "\n", force=True)


DAMAGED = ("the checkpoint is damaged: rerun without --resume to start anew (the tune's outputs are written only "
           "at its end, so nothing else is lost)")


def check_state(doc, path) -> None:
    """A checkpoint's `state.json` has the structure a resumed tune reads (the digest,
    the finished rows, the current row's screen, starts and back-offs); else a
    `ParameterError` naming the first field that does not."""
    def need(ok: bool, field: str, what: str):
        if not ok:
            raise ParameterError(f"--resume: {path}: {field} must be {what}; {DAMAGED}")

    need(isinstance(doc, dict), "the document", "a JSON object")
    need(isinstance(doc.get("digest"), str), "digest", "a string")
    rows = doc.get("rows")
    need(isinstance(rows, list), "rows", "a list")
    for i, r in enumerate(rows):
        need(isinstance(r, dict) and isinstance(r.get("m2"), (int, float)) and isinstance(r.get("sea"), str)
             and r.get("kind") in ROW_KINDS and isinstance(r.get("stages_s"), dict), f"rows[{i}]",
             "a finished row (m2, sea, kind, stages_s, ...)")
    cur = doc.get("current")
    if cur is None:
        return
    need(isinstance(cur, dict), "current", "null or an object")
    key = cur.get("key")
    need(isinstance(key, list) and len(key) == 3 and isinstance(key[0], (int, float)) and isinstance(key[1], str)
         and key[2] in ROW_KINDS, "current.key", "[m2, sea, kind]")
    screen = cur.get("screen")
    if screen is not None:
        need(isinstance(screen, dict) and all(isinstance(screen.get(k), list) for k in ("x", "values", "score", "order")),
             "current.screen", "null or an object of lists x, values, score and order")
        n = len(screen["x"])
        need(all(len(screen[k]) == n for k in ("values", "score", "order"))
             and all(isinstance(i, int) and 0 <= i < n for i in screen["order"]), "current.screen",
             "lists of one length, order indexing them")
    for name in ("starts", "backoff"):
        v = cur.get(name, [])
        need(isinstance(v, list) and all(s is None or isinstance(s, dict) for s in v), f"current.{name}",
             "a list of saved refinements")
    need(isinstance(cur.get("stages", {}), dict), "current.stages", "an object")


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def nominal_figures(problem: Problem, sea: str, control: str, gains: dict, m2, taus) -> list[dict]:
    """The row's figures at the nominal parameters for each winch lag of `taus` (s; 0
    the ideal winch), as `mtaps simulate` computes them (its metrics' grid over
    `problem.check_duration`, the row's winch rate): the positioning run from rest
    against the uncontrolled run (one for all lags: it has no winch to lag), and the
    transient from the initial sway against the run from rest."""
    base = nominal(problem, sea, control, gains, m2)
    rate, _ = _metrics.metric_rate(base)
    ts = _metrics.metric_times(problem.check_duration, rate)
    a = problem.initial_sway_deg
    sway = initial_sway_deg(theta1=a, theta2=a)
    none = simulate(with_control(base, "none"), ts)
    amp_none = np.asarray(_metrics.amplitude_deg(none.q, none.qd, none.t))
    rms_none = np.asarray(_metrics.rms_deg(none.q))
    area_none = _metrics.projected_area(none)["sbp"]
    lo, hi = (np.asarray(x) for x in base.taglines.band)
    upper = hi - problem.limits.headroom * (hi - lo)
    static = float(_metrics.static_cable_tension(base))
    steady = steady_start(len(ts))
    window = _metrics._window(len(ts))
    out = []
    for tau in taus:
        if tau == 0:
            p = set_param(set_param(base, "winch_rate", 0.0), "winch_tau", 0.0)
        else:
            p = set_param(base, "winch_tau", tau)
        pos = simulate(p, ts)
        tra = simulate(p, ts, sway)
        amp = np.asarray(_metrics.amplitude_deg(pos.q, pos.qd, pos.t))
        red, red_mean = (np.asarray(v) for v in _metrics.reduction_pct(amp, amp_none))  # NaN: an undriven angle
        cmd = np.asarray(pos.tension_cmd)[steady:].max(0)
        sat_band, sat_ops = (float(v) for v in _metrics.saturation_pct(tra, p))
        out.append({
            **{f"amplitude_{n}_deg": float(v) for n, v in zip(_metrics.ANGLES, amp)},
            **{f"reduction_{n}_pct": _finite(v) for n, v in zip(_metrics.ANGLES, red)},
            "reduction_mean_pct": _finite(red_mean),
            "reduction_significant_mean_pct": float(_metrics.reduction_pct(_metrics.rms_deg(pos.q), rms_none)[1]),
            "transient_settling_s": _finite(_metrics.transient_settling_time(ts, tra.q, pos.q)),
            "sbp_area_m2": _metrics.projected_area(pos)["sbp"],
            "sbp_area_none_m2": area_none,
            **{f"peak_tension_{n}_N": float(v) for n, v in zip("FNSK", np.asarray(pos.tension).max(0))},
            **{f"headroom_{n}_N": float(v) for n, v in zip("FNSK", upper - cmd)},
            "peak_operator_N": float(np.asarray(pos.operator).max()) if control == "hmclm" else None,
            "operator_margin_N": (float(p.operators.safe_force) - float(np.asarray(pos.operator_cmd)[steady:].max())
                                  if control == "hmclm" else None),
            "min_cable_ratio": float(min(np.asarray(pos.cable_tension).min(),
                                         np.asarray(tra.cable_tension).min()) / static),
            "saturation_tension_pct": float(_metrics.saturation_pct(pos, p)[0]),
            "line_raise_pct": float(100.0 * np.mean((np.asarray(pos.tension) - lo) / (hi - lo))),
            "line_swing_pct": float(100.0 * line_swing(jnp.asarray(pos.tension)[None, window:],
                                                       jnp.reshape(hi - lo, (1, 4)), 1.0)[0]),
            "peak_tension_max_N": float(np.asarray(pos.tension).max()),
            "operator_mean_N": float(np.asarray(pos.operator).mean()) if control == "hmclm" else None,
            "transient_band_pct": sat_band,
            "transient_operator_pct": sat_ops,
        })
    return out


def worst(m: dict) -> dict:
    """The verification batch's worst member of each figure (host arrays), over the
    members that did not diverge (`judge` counts those); None when all did."""
    ok = ~np.asarray(m["diverged"])

    def pick(key, fn, axis=None):
        a = np.asarray(m[key])[ok]
        return _finite(fn(a if axis is None else a[:, axis])) if a.size else None

    return {
        "worst_reduction_mean_pct": pick("reduction_mean_pct", np.min),
        **{f"worst_reduction_{n}_pct": pick("reduction_pct", np.min, k) for k, n in enumerate(_metrics.ANGLES)},
        "worst_transient_settling_s": pick("transient_settling_s", np.max),
        "worst_area_ratio": pick("area_ratio", np.max),
        "worst_headroom_N": pick("tension_margin_N", np.min),
        "worst_operator_margin_N": pick("operator_margin_N", np.min),
        "worst_min_cable_ratio": pick("min_cable_ratio", np.min),
        "worst_transient_band_pct": pick("transient_band_pct", np.max),
        "worst_transient_operator_pct": pick("transient_operator_pct", np.max),
        "median_reduction_mean_pct": pick("reduction_mean_pct", np.median),
        "diverged_members": int(np.count_nonzero(~ok)),
    }


class Runs:
    """The verifications and nominal figures of one tune, each computed once per
    (sea, control, gains, m2, winch): where an HMCLM row falls back to its operators
    detached (`operators_off`), its verification, ideal-winch verification and
    nominal figures are its MTAPS row's, on the same members, and are reused. In
    memory only: a resumed tune recomputes what its earlier process did. Calls go
    through this module's `verify` and `nominal_figures`, so the results are theirs."""

    def __init__(self):
        self._done = {}

    def _once(self, key, compute):
        if key not in self._done:
            self._done[key] = compute()
        return self._done[key]

    def verify(self, problem: Problem, sea: str, control: str, gains: dict, m2, *, real: bool) -> dict:
        """`verify`'s metrics with the tuning winch (`real`) or the ideal one."""
        key = ("verify", problem, sea, control, tuple(sorted(gains.items())), m2, real)
        return self._once(key, lambda: verify(problem, sea, control, gains, m2, real=real, ideal=not real)[not real])

    def figures(self, problem: Problem, sea: str, control: str, gains: dict, m2, taus) -> list[dict]:
        """`nominal_figures`' list, one per lag of `taus`."""
        key = ("figures", problem, sea, control, tuple(sorted(gains.items())), m2, tuple(taus))
        return self._once(key, lambda: nominal_figures(problem, sea, control, gains, m2, taus))


def tune_rows(problem: Problem, seas, controls, masses=(), *, checkpoint: Checkpoint | None = None,
              report=None, targets: dict | None = None, warm=None, operators_row: bool = True):
    """Tune every row (`row_plan`) and return their records, resuming from
    `checkpoint`'s state when it holds one. `report(text)` gets progress lines.
    `warm(key, done)`, if given, returns gains (dicts) a row `key` = (m2, sea, kind)
    also starts from, given the rows `done` before it (a sea-state schedule's
    neighbouring cells, `tuning.schedule.warm_starts`): screened beside the Latin
    hypercube's sets, the best of them is the row's first start."""
    report = report or (lambda text: None)
    checkpoint = checkpoint or Checkpoint(None, "")
    runs = Runs()
    m2_default = float(make_preset(problem.preset).bodies.m2)
    plan = row_plan(seas, controls, [float(m) for m in masses] or [m2_default], operators_row=operators_row)
    done = {(r["m2"], r["sea"], r["kind"]): r for r in checkpoint.state["rows"]}
    t_start = time.perf_counter()
    todo = [k for k in plan if k not in done]
    report(f"{len(todo)} row(s) to tune of {len(plan)}; each: the uncontrolled runs of its "
           f"{problem.phases * problem.draws} robust members, a screen of {problem.search.screen} gain sets, "
           f"{problem.search.starts} refinement(s) of up to {problem.search.iterations} iterations "
           f"({'Adam' if problem.search.step_rule == 'adam' else 'quasi-Newton trust region'}), a verification "
           f"on {problem.verify_members} new members (the first of each compiles its program)")
    for index, (m2, sea, kind) in enumerate(plan):
        key = (m2, sea, kind)
        if key in done:
            continue
        label = f"row {index + 1}/{len(plan)} ({sea}, {kind}, m2 {m2:g} kg)"
        record = _tune_row(problem, key, done, checkpoint, lambda text, label=label: report(f"{label}: {text}"),
                           t_start, targets or {}, runs, warm(key, done) if warm else ())
        done[key] = record
        checkpoint.state["rows"].append(record)
        checkpoint.state["current"] = None
        checkpoint.save()
    return [done[k] for k in plan]


def _tune_row(problem, key, done, checkpoint, report, t_start, targets, runs: Runs | None = None, warm=()):
    """One row, `key` = (m2, sea, kind), on top of the rows `done` before it; `runs`
    the tune's verifications and figures so far (a new `Runs` if None); `warm`, gains
    it also starts from (`tune_rows`)."""
    runs = runs or Runs()
    m2, sea, kind = key
    control = ROW_KINDS[kind][0]
    mt = done.get((m2, sea, "mtaps"))
    op = done.get((m2, sea, "hmclm-operators"))
    fixed = {"K": mt["K"], "B": mt["B"]} if kind == "hmclm-operators" else {}
    stages = {}
    t0 = time.perf_counter()
    report(f"solving the {problem.phases * problem.draws} robust members without control (the reductions' reference)")
    tuner = Tuner(problem, sea, kind, fixed, m2)
    cur = checkpoint.state.get("current")
    if not (cur and cur["key"] == [m2, sea, kind]):
        cur = {"key": [m2, sea, kind], "screen": None, "starts": [], "stages": {}}
        checkpoint.state["current"] = cur
    extra = []
    if kind == "hmclm" and mt and op:  # the operators' tuned gains, also where that row fell back (`operators_off`)
        tuned = op.get("tuned_gains") or op
        extra = [tuner.x_of({"K": mt["K"], "B": mt["B"], "Ki": tuned["Ki"], "Ko": tuned["Ko"]})]
    forced_extra = len(extra)  # the joint row's start from its MTAPS and operators rows
    extra += [tuner.x_of({**tuner.preset_gains, **g}) for g in warm]
    if cur["screen"] is None:
        report(f"screening {problem.search.screen} gain sets on {problem.search.screen_members} members")
        t_screen = time.perf_counter()
        xs, values, sc = tuner.screen(extra)
        order = [int(i) for i in np.argsort(sc, kind="stable")]
        cur["screen"] = {"x": xs.tolist(), "values": values.tolist(), "score": [_finite(v) for v in sc],
                         "order": order}
        cur["stages"]["screen_s"] = time.perf_counter() - t0
        checkpoint.save()
        report(f"screened in {time.perf_counter() - t_screen:.0f} s; refining {problem.search.starts} start(s) from "
               "the best-ranked sets")
    screen = cur["screen"]
    stages["screen_s"] = cur["stages"].get("screen_s", 0.0)
    xs = np.asarray(screen["x"])
    forced = [1] if forced_extra else []  # the MTAPS row with its operators is always a start of the joint row
    if len(extra) > forced_extra:  # else the best-screened warm start
        scores = [screen["score"][i] for i in range(1 + forced_extra, 1 + len(extra))]
        finite = [k for k, v in enumerate(scores) if v is not None]
        if finite:
            forced.append(1 + forced_extra + min(finite, key=lambda k: scores[k]))
    ranked = [i for i in screen["order"] if screen["score"][i] is not None]  # a set whose solve failed never starts
    t1 = time.perf_counter()
    states, starts = [], []
    for k in range(problem.search.starts):
        explored = [path(st) for st in states]
        i = next_start(xs, ranked, explored, forced)
        if i is None:
            report(f"no screened set {START_SEPARATION:.2f} in log-gain from the starts' paths; "
                   f"{k} start{'s' if k != 1 else ''} refined")
            break
        saved = cur["starts"][k] if k < len(cur["starts"]) else None
        state = checkpoint.resume(tuner, saved) if saved else None

        def on_step(st, k=k):
            _save(st, cur["starts"], k, checkpoint)
            h = st.history[-1]
            elapsed = time.perf_counter() - t_start
            report(f"refine start {k + 1}/{problem.search.starts} iteration {st.it}/{problem.search.iterations} "
                   f"objective {h['objective']:.5g} violation {h['violation']:.3g} ({elapsed:.0f} s elapsed)")

        st = tuner.refine(xs[i], state, on_step, explored=explored)
        merged = joined(st, explored)
        if merged:
            report(f"refine start {k + 1}/{problem.search.starts} joined an earlier start's path at iteration "
                   f"{st.it}")
        states.append(st)
        starts.append({"screen_index": i, "iterations": st.it, "joined": merged})
    stages["refine_s"] = cur["stages"].get("refine_s", 0.0) + time.perf_counter() - t1
    cur["stages"]["refine_s"] = stages["refine_s"]
    # Candidates: the screen's best, and each start's last iterates and best smooth-feasible one.
    cands = _distinct([xs[screen["order"][0]]] + [c for st in states for c in _candidates(st)])
    stages["verify_s"] = 0.0
    backoff = cur.setdefault("backoff", [])
    margin = no_margin()  # the constraints' margins, raised by each back-off (`Tuner.backoff`)
    trail = []  # each verification: the gains, what they violated, the margins and robust measures they met
    for attempt in range(problem.search.backoff + 1):
        t2 = time.perf_counter()
        values = tuner.robust(np.stack(cands), margin)
        pick = best_candidate(values)
        if attempt > 0 and pick >= len(cands) - len(BACKOFF_SHRINK) and _feasible(values)[pick]:
            cands, values, pick = _finer_scale(tuner, cands[0], cands, values, pick, margin)
        if attempt > 0 and pick == 0:  # the tightened search found nothing better than the verified gains
            break
        x = cands[pick]
        gains = tuner.gains_of(x)
        report(f"verifying {gains_text(gains)} on {problem.verify_members} new members")
        m = runs.verify(problem, sea, control, gains, m2, real=True)
        stages["verify_s"] += time.perf_counter() - t2
        trail.append({"gains": gains, "violations": judge(m), "margins": dict(zip(CONSTRAINTS, map(float, margin))),
                      "robust_constraints": dict(zip(CONSTRAINTS, map(float, values[pick, 1:])))})
        if attempt == problem.search.backoff:
            break
        tightened, over = tuner.backoff(margin, m, values[pick])
        if not over:
            break
        margin = tightened
        # Back off: the constraints tightened by what verification found over them,
        # refined again from the verified gains; the tightened problem's candidates
        # are the verified gains first, the refinement's iterates and the verified
        # gains scaled down (BACKOFF_SHRINK).
        report(f"verification over a constraint; back-off {attempt + 1}/{problem.search.backoff}, margins "
               f"{', '.join(f'{c} {v:.3g}' for c, v in zip(CONSTRAINTS, margin))}")
        t1 = time.perf_counter()
        saved = backoff[attempt] if attempt < len(backoff) else None
        state = checkpoint.resume(tuner, saved) if saved else None

        def on_backoff(st, attempt=attempt):
            _save(st, backoff, attempt, checkpoint)
            h = st.history[-1]
            report(f"back-off {attempt + 1} iteration {st.it} objective {h['objective']:.5g} "
                   f"violation {h['violation']:.3g} ({time.perf_counter() - t_start:.0f} s elapsed)")

        st = tuner.refine(x, state, on_backoff, iterations=max(1, problem.search.iterations // 2), margin=margin)
        states.append(st)
        cands = _distinct([x, *_candidates(st)]) + [x + math.log(f) for f in BACKOFF_SHRINK]
        stages["refine_s"] += time.perf_counter() - t1
        cur["stages"]["refine_s"] = stages["refine_s"]
    fallback, tuned = None, gains
    if kind != "mtaps" and any(judge(m).values()) and mt and not any(mt["violations"].values()):
        t2 = time.perf_counter()
        kept = operators_off(problem, tuner, sea, mt, m2, report, trail, runs, margin)
        stages["verify_s"] += time.perf_counter() - t2
        if kept:
            control, gains, m, robust_values, fallback = kept
            values, pick = robust_values[None], 0
    t2 = time.perf_counter()  # the ideal winch's verification, of the kept gains alone
    m_ideal = runs.verify(problem, sea, control, gains, m2, real=False)
    stages["verify_s"] += time.perf_counter() - t2
    pareto = []
    if problem.pareto:
        t4 = time.perf_counter()
        pareto = pareto_points(problem, tuner, x, cur, checkpoint, report, t_start, margin)
        stages["pareto_s"] = time.perf_counter() - t4
    t3 = time.perf_counter()
    # The row's own lag and the ideal winch, then the sweep's other lags: each run once.
    taus = list(dict.fromkeys([problem.tau, 0.0] + [t * problem.time_scale for t in WINCH_SWEEP_S]))
    figures = dict(zip(taus, runs.figures(problem, sea, control, gains, m2, taus)))
    nom, ideal = figures[problem.tau], figures[0.0]
    sweep = [{"winch_tau_s": t * problem.time_scale,
              "reduction_mean_pct": figures[t * problem.time_scale]["reduction_mean_pct"],
              "transient_settling_s": figures[t * problem.time_scale]["transient_settling_s"]} for t in WINCH_SWEEP_S]
    stages["nominal_s"] = time.perf_counter() - t3
    violations = judge(m)
    w = worst(m)
    wi = worst(m_ideal)
    base = nominal(problem, sea, control, gains, m2)
    record = {
        "preset": problem.preset, "control": control, "kind": kind, "sea": sea, "m2": m2,
        "sbp_length": float(base.bodies.sbp_length),
        **{g: gains.get(g) for g in GAIN_NAMES},
        "winch_tau_s": float(base.taglines.winch_tau), "winch_rate_N_per_s": float(base.taglines.winch_rate),
        **nom, **w,
        "ideal_reduction_mean_pct": ideal["reduction_mean_pct"],
        "ideal_transient_settling_s": ideal["transient_settling_s"],
        "ideal_worst_reduction_mean_pct": wi["worst_reduction_mean_pct"],
        "ideal_worst_transient_settling_s": wi["worst_transient_settling_s"],
        "violations": violations,
        "fallback": fallback,
        "tuned_gains": tuned,
        "violated": violated_text(violations, m, problem.verify_members),
        **exceedance_columns(m),
        "targets_missed": missed_targets(sea, nom, w, targets),
        "robust_objective": float(values[pick, 0]),
        "backoff_margins": dict(zip(CONSTRAINTS, map(float, margin))),
        "verifications": trail,
        "robust_constraints": dict(zip(CONSTRAINTS, map(float, values[pick, 1:]))),
        "screen_best": tuner.gains_of(xs[screen["order"][0]]),
        "winch_sweep": sweep,
        "pareto": pareto,
        "history": [list(st.history) for st in states],
        "starts": starts,
        "stages_s": stages,
    }
    if kind == "hmclm-operators" and mt:
        record["operators_add_pct"] = {  # None for an angle the sea does not drive
            n: None if nom[f"reduction_{n}_pct"] is None or mt[f"reduction_{n}_pct"] is None
            else nom[f"reduction_{n}_pct"] - mt[f"reduction_{n}_pct"] for n in (*_metrics.ANGLES, "mean")}
    # the nominal run (the preset's own values, one sea phase) is not one of the verification members, so
    # the members' worst may lie above it
    report(done_line(sum(stages.values()), nom, w, problem.verify_members, record["violated"]))
    return record


def violated_text(violations: dict, m: dict, members: int) -> str:
    """What a row violates, for its table: the members over each deterministic
    constraint, or each statistical constraint's probability over its target."""
    st = m.get("statistics")
    if st is None:
        return ",".join(f"{c} in {n} of {members}" for c, n in violations.items() if n)
    over = [f"{c} p {st['probability'][c]:.3g} > {st['exceedance_probability']:g}"
            for c in CONSTRAINTS if violations.get(c)]
    if violations.get("diverged"):
        over.append(f"diverged in {violations['diverged']} of {members}")
    return ",".join(over)


def exceedance_columns(m: dict) -> dict:
    """A statistical row's columns (`measures.statistical_verdict`): each constraint's
    probability over the exposure and its 95 % interval's top, the crossing check's
    verdict, and the whole verdict as `exceedance`; nothing for a deterministic row."""
    st = m.get("statistics")
    if st is None:
        return {}
    bad = [f"{c['output']} {c['counted']} counted, {c['estimated']:.0f} estimated" for c in st["checks"] if not c["ok"]]
    return {
        **{f"p_{c}": st["probability"][c] for c in CONSTRAINTS},
        **{f"p_{c}_hi": st["probability_ci"][c][1] for c in CONSTRAINTS},
        "crossing_check": {True: "ok", None: "not checked (no level crossed 50 times)"}.get(
            st["checks_ok"], "FAILED: " + "; ".join(bad)),
        "exceedance": st,
    }


def done_line(seconds: float, nom: dict, worst: dict, verify_members: int, violated: str) -> str:
    """The line a row ends with: what its reductions are (the mean over the angles the
    sea drives of the sway amplitude's reduction against the same run without control)
    on the nominal run, which is no verification member, and at worst over those members."""
    return (f"done in {seconds:.0f} s: sway amplitude reduced against the same run without control (the mean "
            f"over those of theta1, psi1, theta2, psi2 the sea drives) by {_f(nom['reduction_mean_pct'])} % on the "
            f"nominal run (the preset's values, one sea phase), by at least {_f(worst['worst_reduction_mean_pct'])} % on each of "
            f"the {verify_members} verification members; settling within "
            f"{_f(worst['worst_transient_settling_s'], 2)} s on every member; {violated or 'every constraint met'}")


def operators_off(problem: Problem, tuner: Tuner, sea: str, mt: dict, m2: float, report, trail: list,
                  runs: Runs | None = None, margin=None):
    """The fallback of an HMCLM row whose every kept gain set stays over a constraint
    on verification, when its sea's MTAPS row met every one: the MTAPS row's K and B
    with the operators' gains at zero (they hold their lines at the taut tension of
    Eq. 26 and pull no more), then, if those lines alone break a constraint, the
    operators detached (the MTAPS control itself). Each is verified on the row's own
    new members; the first that meets every constraint is returned as (control,
    gains, verification metrics, robust values (4,), note), else None (the row keeps
    its least violating set). A detached row's robust values are its MTAPS row's
    (the same gains, law and robust draws). `trail` gets each verification. The
    row's record keeps the search's own last verified gains as `tuned_gains`, from
    which the joint row starts as it does from an operators' row that met them.
    `runs` (a new `Runs` if None) holds the tune's verifications: the detached
    option's is its MTAPS row's, computed once. `margin` is the row's back-off
    (`no_margin` if None), in the robust values and recorded in `trail`."""
    margin = no_margin() if margin is None else margin
    runs = runs or Runs()
    options = (
        ("hmclm", {"K": mt["K"], "B": mt["B"], "Ki": 0.0, "Ko": 0.0},
         "operators at zero gains (K_i = K_o = 0: taut lines, no pull)"),
        ("mtaps", {"K": mt["K"], "B": mt["B"]},
         "operators detached (the MTAPS row's law and gains)"),
    )
    for control, gains, note in options:
        report(f"every kept gain set over a constraint; verifying the fallback: {note}")
        m = runs.verify(problem, sea, control, gains, m2, real=True)
        violations = judge(m)
        entry = {"gains": gains, "violations": violations, "fallback": note,
                 "margins": dict(zip(CONSTRAINTS, map(float, margin)))}
        trail.append(entry)
        if any(violations.values()):
            continue
        if control == "hmclm":  # the robust batch's values, only for the option kept
            with np.errstate(divide="ignore"):  # log(0) = -inf: exp(-inf) = 0 exactly in `with_gains`
                values = tuner.robust(tuner.x_of(gains), margin)[0]
        else:
            values = np.array([mt["robust_objective"], *(mt["robust_constraints"][c] for c in CONSTRAINTS)])
        entry["robust_constraints"] = dict(zip(CONSTRAINTS, map(float, values[1:])))
        return control, gains, m, values, note
    return None


BACKOFF_SHRINK = (0.8, 0.64, 0.5, 0.25, 0.1)
"""Factors on every gain of the verified set, candidates of each back-off beside its
refinement's iterates: a weaker law commands less, so when the refinement cannot
trade reduction for the tightened margin within its iterations (its iterates all
over the tightened batch), a scaled-down set may meet it. The last two are a last
resort, kept only where nothing stronger meets the tightened batch: for the
operators' row, whose K and B are the MTAPS row's (met on its own verification), a
tenth of the verified K_i and K_o leaves the operators little to add and the lines
close to that row's commands."""


SCALE_STEPS = 7
"""Factors tried between a kept `BACKOFF_SHRINK` factor and the one above it (`_finer_scale`)."""


def _finer_scale(tuner: Tuner, x, cands: list, values, pick: int, margin=None):
    """When a back-off keeps a scaled-down set (the last `BACKOFF_SHRINK` candidates),
    the `SCALE_STEPS` factors between it and the next larger one (geometric, one
    robust call with the back-off's `margin`), so that the kept set gives up no more
    reduction than the tightened constraint needs; returns the extended candidates,
    their values and the pick."""
    k = pick - (len(cands) - len(BACKOFF_SHRINK))
    above = 1.0 if k == 0 else BACKOFF_SHRINK[k - 1]
    extra = [x + math.log(f) for f in np.geomspace(above, BACKOFF_SHRINK[k], SCALE_STEPS + 2)[1:-1]]
    values = np.concatenate([values, tuner.robust(np.stack(extra), margin)])
    return cands + extra, values, best_candidate(values)


def _feasible(values) -> np.ndarray:
    """Which rows of robust values (m, 4) meet every constraint with a finite objective."""
    return np.all(values[:, 1:] <= 0, axis=1) & np.isfinite(values[:, 0])


def best_candidate(values) -> int:
    """The candidate to keep among robust values (m, 4): the feasible one with the
    lowest objective, else the least violating."""
    feasible = _feasible(values)
    if np.any(feasible):
        return int(np.flatnonzero(feasible)[np.argmin(values[feasible, 0])])
    return int(np.argmin(np.maximum(values[:, 1:], 0).max(1)))


def _distinct(xs) -> list:
    """`xs` without repeats (equal arrays), in order: a candidate list whose first
    entry stands for itself alone."""
    out = []
    for x in xs:
        if not any(np.array_equal(x, y) for y in out):
            out.append(np.asarray(x))
    return out


def _candidates(state) -> list:
    """A refinement's candidates for the exact law: its last iterate, those of the
    `KEEP_TAIL` before it that the smooth measures found over a constraint, and its
    best iterate feasible on the smooth measures."""
    tail = [np.asarray(h["x"]) for h in state.history[-KEEP_TAIL:] if not h["feasible"]]
    return [np.asarray(state.x), *tail] + ([np.asarray(state.best["x"])] if state.best else [])


KEEP_TAIL = 3
"""Iterates before a refinement's last that the exact law judges too: where a
constraint is active the smooth measures (conservative by up to their width times
the log of the samples) call iterates infeasible that the exact law meets, and the
last iterates circle the constraint's edge. A tail iterate the smooth measures
found feasible is not judged: its smooth objective lies above the best feasible
iterate's, which is judged, and the exact law could rank them otherwise only by the
laws' difference where lines saturate (the transient), a share of the last steps'
small changes. Each candidate costs one robust evaluation (about 1 s at full
scale), in chunks of `SCREEN_CHUNK`: a row of two starts that met every constraint
to the end fits in one chunk, where it took two."""


def _save(state, slots: list, k: int, checkpoint: Checkpoint):
    """Store a refinement's state in slot `k` of a checkpoint list and save it."""
    doc = state.to_json()
    if k < len(slots):
        slots[k] = doc
    else:
        slots.append(doc)
    checkpoint.save()


def pareto_points(problem: Problem, tuner: Tuner, x, cur: dict, checkpoint: Checkpoint, report, t_start,
                  margin=None) -> list:
    """The trade-off: for each weight of `problem.pareto` on `problem.pareto_term`
    (default the effort), the row refined again from its gains `x` with that weight
    (the other weights the row's; half the iterations; the constraints with the
    row's back-off `margin`, `no_margin` if None), its best
    robust candidate, and that candidate's nominal figures at the row's winch lag:
    mean reduction, settling, the lines' tension swing and peak tension, the
    operators' peak and mean pull."""
    saved = cur.setdefault("pareto", [])
    terms = tuner.terms.copy()
    term = problem.pareto_term
    out = []
    for j, weight in enumerate(problem.pareto):
        tuner.terms = np.where(np.arange(len(terms)) == TERMS.index(term), weight, terms)
        state = checkpoint.resume(tuner, saved[j]) if j < len(saved) else None

        def on_step(st, j=j):
            _save(st, saved, j, checkpoint)
            report(f"pareto {term} weight {problem.pareto[j]:g} iteration {st.it} objective "
                   f"{st.history[-1]['objective']:.5g} ({time.perf_counter() - t_start:.0f} s elapsed)")

        st = tuner.refine(x, state, on_step, iterations=max(1, problem.search.iterations // 2), margin=margin)
        cands = _distinct([x, *_candidates(st)])
        values = tuner.robust(np.stack(cands), margin)
        pick = best_candidate(values)
        feasible = _feasible(values)
        gains = tuner.gains_of(cands[pick])
        (fig,) = nominal_figures(problem, tuner.sea, tuner.control, gains, tuner.m2, [problem.tau])
        out.append({
            "term": term, "weight": float(weight), **{g: gains.get(g) for g in GAIN_NAMES},
            "robust_objective": float(values[pick, 0]), "robust_feasible": bool(feasible[pick]),
            **{k: fig[k] for k in PARETO_FIGURES},
        })
    tuner.terms = terms
    return out
