"""The fit's problem: the free parameters (`model_parameter`, one record's or shared,
biases, initial angles and rates; their bounds) and the model's prediction of each
record's channels (`predict`), stacked by record structure into one weighted
residual (`_build_residual`) that the least squares (`estimate`) minimises."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._xla import jit
from ..model import params as _params
from ..model.kinematics import _rz, direction, rotation_matrix
from ..model.params import PARAMETERS, Params, set_param
from ..model.simulate import SolverConfig, simulate
from ..sea.records import SWING
from .estimate import FreeParameter
from .experiments import TENSIONS, Experiment

FIT_SOLVER = SolverConfig(adjoint="forward", max_steps=20_000)
"""Forward-mode adjoint for `jax.linearize`/`jacfwd`. The default tolerances (rtol
1e-6, atol 1e-8) keep the model's error near 1e-7 rad, four orders under a 0.05 deg
(8.7e-4 rad) sensor noise; 1e-7 costs 1.6x the steps for no change in the estimates.
A 60 s prototype record takes ~1,100 steps; the step limit (18x that) makes a trial
point with absurd parameters fail fast: a failed solve gives NaN residuals, which the
optimiser rejects (the final optimum is checked, `identify`)."""
DEFAULT_SPAN = 10.0
"""Where a parameter has no plausible range, the scatter and the spectral search stay
within a factor of 10 of its start (10 internal scales for a signed one)."""
PARAM_SCALES = {"m": 0.1, "deg": 1.0, "N": 1.0}
"""Scale of a signed parameter's internal coordinate (value / scale), by unit."""
NAME_SCALES = {"roll_axis_z": 1.0, "pitch_axis_z": 1.0}
"""Scales by name, where the unit's misleads: Table 2's amplitudes move by only 0.1 to
0.3 deg per metre of an axis's height, so a fit moves it by metres; in metres, the
optimiser's per-step limit allows 0.7 m a step instead of 0.07 m."""


# --- free parameters ---


def model_parameter(name: str, start, params: Params, *, label: str | None = None) -> FreeParameter:
    """A free model parameter (a name of `mtaps params`) starting at `start` (edge
    units; None: its value in `params`): log-scaled if positive, else linear on
    `PARAM_SCALES`. `label` names it in the fit (default: `name`)."""
    label = label or name
    if name not in PARAMETERS:
        known = ", ".join(PARAMETERS)
        raise ParameterError(
            f"unknown free parameter {name!r}; known: {known}, bias_<channel>, <angle>_0, <angle>_dot_0 (see `mtaps params`)"
        )
    spec = PARAMETERS[name]
    if spec.kind == "flag":
        raise ParameterError(f"{name} is a switch (0 or 1), not a parameter to fit")
    v0 = float(spec.to_edge(float(spec.get(params))) if start is None else start)
    to_si = math.pi / 180 if spec.is_angle else 1.0
    if spec.kind in ("positive", "nonneg"):
        if not v0 > 0:
            raise ParameterError(
                f"free parameter {label!r} starts at {v0:g} {spec.unit}; a positive parameter is fitted "
                "on a log scale and needs a positive start (give one with --start)"
            )
        return FreeParameter(label, v0, spec.unit, "log", to_si=to_si)
    scale = NAME_SCALES.get(name, PARAM_SCALES.get(spec.unit, 1.0))
    return FreeParameter(label, v0, spec.unit, "linear", scale=scale, to_si=to_si)


INITIAL_RATES = tuple(f"{a}_dot" for a in SWING)
"""The initial rates' names (`theta1_dot_0@RECORD` ... frees one, in deg/s)."""
INITIAL_SCALES = {"deg": 1.0, "deg/s": 1.0}
"""Internal scales of an initial angle (1 deg) and an initial rate (1 deg/s): a 1 deg/s
rate moves a 0.4 Hz swing by 0.4 deg, the size of change an angle's 1 deg scale makes."""
_RIGID_TEXT = ("with the rigid clamp the SBP follows the cable (theta2 = theta1, psi2 = psi1, equal rates): "
               "free theta1's and psi1's initial values, not the SBP's")


def initial_index(base: str) -> int | None:
    """The state index (0-3 the angles, 4-7 their rates) of an initial value's name
    without `@RECORD` (`theta1_0`, `theta1_dot_0` ...), or None if `base` names none."""
    if not base.endswith("_0"):
        return None
    stem = base[:-2]
    if stem in SWING:
        return SWING.index(stem)
    if stem in INITIAL_RATES:
        return 4 + INITIAL_RATES.index(stem)
    return None


def initial_name(i: int) -> str:
    """The free name (without `@RECORD`) of state index i's initial value."""
    return f"{SWING[i]}_0" if i < 4 else f"{INITIAL_RATES[i - 4]}_0"


def _follows_cable(e: Experiment, i: int) -> bool:
    """Whether state index i of experiment e is the SBP's under the rigid clamp (set by
    the cable's, not free)."""
    return bool(e.params.rigid_clamp) and i % 4 >= 2


def with_initial_rates(names, experiments) -> list[str]:
    """`names` with each free initial angle's rate added (`<angle>_dot_0@RECORD`) where
    its record has no rate column (`<angle>_dot`) and the rate is not already free: a
    record's initial state is estimated, angles and rates together
    (docs/identification.md, "Initial state"). The rates follow their angles' order,
    after the names given."""
    by_name = {e.name: e for e in experiments}
    given = set(names)
    added = []
    for raw in names:
        base, _, rec = raw.partition("@")
        i = initial_index(base)
        if i is None or i >= 4:
            continue
        for e in ([by_name[rec]] if rec in by_name else experiments if not rec else []):
            if _follows_cable(e, i) or e.initial.get(SWING[i], {}).get("rate_source", "").startswith("column"):
                continue
            nm = f"{initial_name(4 + i)}@{e.name}"
            if nm not in given and f"{initial_name(4 + i)}" not in given and nm not in added:
                added.append(nm)
    return list(names) + added


@dataclasses.dataclass(frozen=True)
class _Target:
    """What a free value sets: a model parameter, a channel's bias or an initial angle,
    in all experiments (record None) or one."""

    kind: str  # param | bias | initial
    key: str  # parameter name, channel, or state index (0-3 angles, 4-7 rates)
    record: str | None


def _parse_free(names, experiments, start) -> tuple[list[FreeParameter], list[_Target]]:
    by_name = {e.name: e for e in experiments}
    free, targets = [], []
    seen = set()
    start = dict(start or {})
    for raw in names:
        base, _, rec = raw.partition("@")
        rec = rec or None
        if rec is not None and rec not in by_name:
            raise ParameterError(f"free parameter {raw!r}: no record named {rec!r} (records: {', '.join(by_name)})")
        scope = [by_name[rec]] if rec else experiments
        if base.startswith("bias_"):
            ch = base[5:]
            if not any(ch in e.channels for e in scope):
                raise ParameterError(f"free parameter {raw!r}: no fitted channel {ch!r} in the records")
            unit = "deg" if ch in SWING else "N"
            fp = FreeParameter(raw, float(start.pop(raw, 0.0)), unit, "linear",
                               scale=0.1 if unit == "deg" else 1.0, to_si=math.pi / 180 if unit == "deg" else 1.0)
            tgt = _Target("bias", ch, rec)
        elif (i := initial_index(base)) is not None:
            if rec is None:
                # one per record; the SBP's angles (and rates) of a rigid-clamp record follow the cable's
                expanded = [f"{raw}@{e.name}" for e in experiments if not _follows_cable(e, i)]
                if not expanded:
                    raise ParameterError(f"free parameter {raw!r}: {_RIGID_TEXT}")
                for nm in expanded:
                    if nm not in names:
                        f2, t2 = _parse_free([nm], experiments, {nm: start[raw]} if raw in start else {})
                        free += f2
                        targets += t2
                start.pop(raw, None)
                continue
            if _follows_cable(by_name[rec], i):
                raise ParameterError(f"free parameter {raw!r}: record {rec} has the rigid clamp; {_RIGID_TEXT}")
            v0 = math.degrees(by_name[rec].y0[i])
            unit = "deg" if i < 4 else "deg/s"
            fp = FreeParameter(raw, float(start.pop(raw, v0)), unit, "linear",
                               scale=INITIAL_SCALES[unit], to_si=math.pi / 180)
            tgt = _Target("initial", str(i), rec)
        else:
            fp = model_parameter(base, start.pop(raw, None), scope[0].params, label=raw)
            tgt = _Target("param", base, rec)
        if raw in seen:
            raise ParameterError(f"free parameter {raw!r} is given twice")
        seen.add(raw)
        free.append(fp)
        targets.append(tgt)
    if start:
        raise ParameterError(f"start values for parameters that are not free: {', '.join(start)}")
    return free, targets


# --- the residual ---


def _angles_earth(params: Params, t, q):
    """Crane-frame swing angles (n, 4) to the earth frame (as an IMU measuring
    absolute tilt reports them): each body's direction rotated by the slew and the
    ship's attitude, then read back as Eq. 2's angles."""
    def one(ti, qi):
        x, _, _ = params.sea.motion(ti)
        R = rotation_matrix(x[0], x[1], jnp.zeros_like(x[0]))
        out = []
        for th, ps in ((qi[0], qi[1]), (qi[2], qi[3])):
            e = R @ _rz(params.crane.slew, jnp.stack(direction(th, ps)[0]))
            out += [jnp.arctan2(e[0], -e[2]), jnp.arcsin(jnp.clip(-e[1], -1.0, 1.0))]
        return jnp.stack(out)

    return jax.vmap(one)(t, q)


def predict(params: Params, ts, y0, channels, frames, solver: SolverConfig = FIT_SOLVER):
    """The model's value of each channel (n, c), SI units."""
    traj = simulate(params, ts, y0, solver=solver, throw=False)
    earth = None
    cols = []
    for c, fr in zip(channels, frames):
        if c in SWING:
            i = SWING.index(c)
            if fr == "earth":
                earth = _angles_earth(params, traj.t, traj.q) if earth is None else earth
                cols.append(earth[:, i])
            else:
                cols.append(traj.q[:, i])
        elif c in TENSIONS:
            cols.append(traj.tension[:, TENSIONS.index(c)])
        else:
            cols.append(traj.cable_tension)
    return jnp.stack(cols, axis=1)


def _group_key(e: Experiment):
    return (e.ts.shape[0], e.channels, e.frames, jax.tree_util.tree_structure(e.params))


def _groups(experiments):
    groups: dict = {}
    for k, e in enumerate(experiments):
        groups.setdefault(_group_key(e), []).append(k)
    return list(groups.values())


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def _build_residual(experiments, free, targets):
    """The weighted residual over all experiments and its data (args)."""
    groups = _groups(experiments)
    names = [e.name for e in experiments]
    args = []
    for idx in groups:
        es = [experiments[k] for k in idx]
        args.append({
            "params": _stack([e.params for e in es]),
            "ts": jnp.asarray(np.stack([e.ts for e in es])),
            "y0": jnp.asarray(np.stack([e.y0 for e in es])),
            "data": jnp.asarray(np.stack([e.data for e in es])),
            "sigma": jnp.asarray(np.stack([e.sigma for e in es])),
        })
    statics = [(experiments[idx[0]].channels, experiments[idx[0]].frames) for idx in groups]

    def masks(idx, tgt):
        return np.array([tgt.record is None or tgt.record == names[k] for k in idx])

    def residual(values, stage):
        args, horizon, solver = stage
        out = []
        for idx, a, (channels, frames) in zip(groups, args, statics):
            params, y0 = a["params"], a["y0"]
            rigid = bool(experiments[idx[0]].params.rigid_clamp)  # static: one value per group
            bias = jnp.zeros(a["sigma"].shape, dtype=a["sigma"].dtype)
            for j, (f, tgt) in enumerate(zip(free, targets)):
                mask = masks(idx, tgt)
                if not mask.any():
                    continue
                v = values[j] * f.to_si
                if tgt.kind == "param":
                    cur = PARAMETERS[tgt.key].get(params)
                    params = set_param(params, tgt.key, jnp.where(mask, v, cur), edge_units=False)
                elif tgt.kind == "bias":
                    if tgt.key in channels:
                        col = channels.index(tgt.key)
                        bias = bias.at[:, col].add(jnp.where(mask, v, 0.0))
                else:
                    for i in _state_indices(int(tgt.key), rigid):
                        y0 = y0.at[:, i].set(jnp.where(mask, v, y0[:, i]))
            # Integrate only over the window: later save times collapse onto its end.
            ts = jnp.minimum(a["ts"], a["ts"][:, :1] + horizon)
            pred = jax.vmap(lambda p, t, y: predict(p, t, y, channels, frames, solver))(params, ts, y0)
            r = (pred + bias[:, None, :] - a["data"]) / a["sigma"][:, None, :]
            inside = (a["ts"] - a["ts"][:, :1]) <= horizon  # the continuation's window
            out.append(jnp.where(inside[:, :, None], r, 0.0).ravel())
        return jnp.concatenate(out)

    return residual, args, groups


def _residual_blocks(experiments, groups, r) -> dict[str, np.ndarray]:
    """The weighted residual vector split per record, back in SI units: (n, c) of
    model + bias - measured."""
    out, offset = {}, 0
    for idx in groups:
        for k in idx:
            e = experiments[k]
            n, c = e.data.shape
            out[e.name] = r[offset : offset + n * c].reshape(n, c) * e.sigma
            offset += n * c
    return out


@functools.cache
def _predict_jit(channels, frames):
    """`predict` jitted per channel layout (the parameters, times and solver traced)."""
    return jit(lambda p, ts, y0, solver: predict(p, ts, y0, channels, frames, solver))


def _apply_shared(e: Experiment, values, free, targets) -> tuple[Params, np.ndarray]:
    """Experiment `e`'s parameters with the fit's shared values (edge units, in the
    order of `free`), and the shared sensor biases on its channels (c,) SI. Values of
    one record (`NAME@RECORD`, initial angles) do not apply."""
    params = e.params
    bias = np.zeros(len(e.channels))
    for v, f, tgt in zip(values, free, targets):
        if tgt.record is not None:
            continue
        if tgt.kind == "param":
            params = set_param(params, tgt.key, v * f.to_si, edge_units=False)
        elif tgt.kind == "bias" and tgt.key in e.channels:
            bias[e.channels.index(tgt.key)] += v * f.to_si
    return params, bias


def _fitted_run(e: Experiment, values, free, targets) -> tuple[Params, np.ndarray]:
    """Experiment `e`'s parameters and initial state with every fitted value that
    applies to it: shared ones, its own (`NAME@RECORD`) and its initial angles."""
    params, y0 = e.params, np.array(e.y0, dtype=float)
    for v, f, tgt in zip(values, free, targets):
        if tgt.record not in (None, e.name):
            continue
        if tgt.kind == "param":
            params = set_param(params, tgt.key, v * f.to_si, edge_units=False)
        elif tgt.kind == "initial":
            for i in _state_indices(int(tgt.key), bool(e.params.rigid_clamp)):
                y0[i] = v * f.to_si
    return params, y0


def _state_indices(i: int, rigid: bool) -> tuple[int, ...]:
    """The state entries an initial value sets: its own, and with the rigid clamp the
    SBP's that follows a cable's angle or rate."""
    return (i, i + 2) if rigid and i % 4 < 2 else (i,)

# --- starts and windows ---


def _bounds(f: FreeParameter, target: _Target, params: Params) -> tuple[float, float]:
    """Edge-unit bounds within which starts are drawn: the parameter's plausible range
    (`model.params.plausible_range`, scaled by the record's own nominal values, `params`)
    for a model parameter, else `DEFAULT_SPAN` about its start."""
    if target.kind == "param":
        try:
            lo, hi = _params.plausible_range(target.key, params)  # edge units
            if f.transform == "log":
                lo = max(lo, f.start / 1e3, 1e-300)
            if lo < hi:
                return float(lo), float(hi)
        except (KeyError, ParameterError, TypeError):
            pass
    if f.transform == "log":
        return f.start / DEFAULT_SPAN, f.start * DEFAULT_SPAN
    return f.start - DEFAULT_SPAN * f.scale, f.start + DEFAULT_SPAN * f.scale


def _at_record_value(f: FreeParameter, target: _Target, params: Params) -> FreeParameter:
    """`f` started at its value in `params` (a model parameter's), so that `_bounds`
    scales a plausible range, or spans `DEFAULT_SPAN`, about the record's value rather
    than about a rough start."""
    if target.kind != "param":
        return f
    spec = PARAMETERS[target.key]
    value = float(spec.to_edge(float(spec.get(params))))
    return dataclasses.replace(f, start=value) if (value > 0 or f.transform == "linear") else f
