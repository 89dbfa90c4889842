"""Control laws: the MTAPS tension allocation (Eqs. 24, 25), the operators' pull
(Eq. 26) and the operator's safety limits (Eqs. 27 to 32).

Each law has an exact form (switches and clips, for evaluation) and a smooth form
(softplus in place of the ramp and of the upper clip, with a width `sharpness` in N,
for gradients). The smooth form is bounded by a final hard clip into the same band,
so the band and the safe force hold exactly in both forms; it converges to the exact
law as `sharpness -> 0` (error at most `sharpness * log 2` per switch).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._errors import ParameterError
from . import vec as vec
from .kinematics import rest_line_directions

# Lines (F, N, S, K) act on axes (theta, psi, psi, theta); each pulls toward +axis (+1)
# or -axis (-1), where the theta axis is +x2 and the psi axis is -y2 (Eq. 2).
_LINE_AXIS = (0, 1, 1, 0)
_LINE_SIDE = (1.0, 1.0, -1.0, -1.0)
MIN_DIRECTION_COSINE = 0.05
"""Below this direction cosine on its axis a line's raise fades linearly to zero: a
line nearly perpendicular to its axis would otherwise ask for an unbounded tension,
and a line that has swung to the wrong side of the ASPD (cosine <= 0) would push the
sway instead of resisting it, so it is never raised."""


def resisting_cosines(dirs):
    """Each line's direction cosine on the axis it resists (`_LINE_AXIS`, `_LINE_SIDE`):
    positive while its outlet is on the side of the ASPD from which it resists the sway.
    `dirs`: unit vectors from P1 to the outlets (F, N, S, K), shaped (4, 3, ...);
    returns (..., 4)."""
    axis_cos = (dirs[:, 0], -dirs[:, 1])  # on the theta (+x2) and psi (-y2) axes
    return jnp.stack([_LINE_SIDE[i] * axis_cos[_LINE_AXIS[i]][i] for i in range(4)], axis=-1)


def ramp(x, smooth: bool, sharpness):
    """max(x, 0), or its softplus approximation s log(1 + exp(x / s))."""
    if smooth:
        return sharpness * jax.nn.softplus(x / sharpness)
    return jnp.maximum(x, 0.0)


def cap(x, upper, smooth: bool, sharpness):
    """min(x, upper), or its smooth form upper - ramp(upper - x)."""
    if smooth:
        return upper - ramp(upper - x, True, sharpness)
    return jnp.minimum(x, upper)


def into_band(x, lo, hi):
    """x clipped into [lo, hi], with the derivative 1 where x sits on a bound: a line's
    command rests on its band's lower bound (its minimum) whenever its ramp is off, and
    `jnp.clip`'s derivative there is 1/2 (the mean of its one-sided ones), which would
    halve the tension law's stiffness and damping in the model linearised at rest
    (`analysis.linear`, `analysis.spectral`). The values are `jnp.clip`'s."""
    return jnp.where(x < lo, lo, jnp.where(x > hi, hi, x))


def _unit_towards(points, origin):
    out = []
    for p in points:
        r = vec.sub(p, origin)
        out.append(vec.scale(1.0 / jnp.sqrt(vec.dot(r, r)), r))
    return out


class TaglineForces(NamedTuple):
    commanded: jnp.ndarray  # (4,) N, before the band's clip
    applied: jnp.ndarray  # (4,) N, within [F_s - delta, F_s + delta], 0 when detached
    directions: jnp.ndarray  # (4, 3) unit vectors from P1 to each outlet, crane frame
    force: jnp.ndarray  # (3,) N, net tagline force on P1, crane frame


def _line_terms(taglines, outlets, p1, q, qd):
    """The tagline law's linear part: the unit vectors from P1 to the outlets, and per
    line (F, N, S, K) its pull's demand on its axis before the ramp, -side u_axis
    (N; u = K angle + B rate + the feed-forward), its direction cosine c on that axis
    and its gate (1 where c >= MIN_DIRECTION_COSINE, fading to 0 on the wrong side)."""
    dirs = _unit_towards(outlets, p1)
    lo = [taglines.band[0][i] for i in range(4)]
    axis_cos = [(d[0], -d[1]) for d in dirs]  # on the theta (+x2) and psi (-y2) axes
    static = [sum(lo[i] * axis_cos[i][k] for i in range(4)) for k in (0, 1)]
    u = [
        taglines.K * q[k] + taglines.B * qd[k] + taglines.feedforward * static[k]
        for k in (0, 1)
    ]
    terms = []
    for i in range(4):
        side, k = _LINE_SIDE[i], _LINE_AXIS[i]
        c = side * axis_cos[i][k]
        terms.append((-side * u[k], c, jnp.clip(c / MIN_DIRECTION_COSINE, 0.0, 1.0)))
    return dirs, terms


def tagline_demands(taglines, outlets, p1, q, qd):
    """Each line's raise above its minimum as the law demands it before the ramp
    (N, a list of four scalars): gate x / max(c, MIN_DIRECTION_COSINE) for the demand
    x on its axis (`_line_terms`). The exact law commands F_s - delta plus its positive
    part, so a line's command exceeds a level above its minimum exactly when this
    linear function of the state does (`analysis.spectral`'s exceedance statistics).
    Zero for disabled lines."""
    _, terms = _line_terms(taglines, outlets, p1, q, qd)
    return [taglines.enabled * gate * x / jnp.maximum(c, MIN_DIRECTION_COSINE) for x, c, gate in terms]


def tagline_targets(taglines, outlets, p1, q, qd, smooth: bool, sharpness):
    """The tagline law on components: `outlets` a sequence of four 3-tuples, `p1` a
    3-tuple, `q` and `qd` sequences of scalars. Returns (commanded, target,
    directions): the law's tensions before and after the band's clip (the winches'
    target), as lists of scalars, and the unit vectors from P1 to the outlets."""
    dirs, terms = _line_terms(taglines, outlets, p1, q, qd)
    lo, hi = taglines.band
    on = taglines.enabled
    commanded, target = [], []
    for i, (x, c, gate) in enumerate(terms):
        cmd = lo[i] + gate * ramp(x, smooth, sharpness) / jnp.maximum(c, MIN_DIRECTION_COSINE)
        app = into_band(cap(cmd, hi[i], smooth, sharpness), lo[i], hi[i])
        commanded.append(on * cmd)
        target.append(on * app)
    return commanded, target, dirs


def line_force(applied, dirs):
    """N, the net pull (a 3-tuple) on P1 of lines with tensions `applied` along `dirs`."""
    return vec.total([vec.scale(applied[i], dirs[i]) for i in range(4)])


def tagline_components(taglines, outlets, p1, q, qd, smooth: bool, sharpness):
    """The tagline law with an ideal winch (`tagline_targets`): returns (commanded,
    applied, directions, force), the applied tensions being the target."""
    commanded, applied, dirs = tagline_targets(taglines, outlets, p1, q, qd, smooth, sharpness)
    return commanded, applied, dirs, line_force(applied, dirs)


def winch(taglines, target, state, smooth: bool):
    """The tagline winches: each line's applied tension and its rate, from the law's
    `target` and the winch's `state` (lists of four scalars, N).

    A first-order lag, dT/dt = (target - T) / winch_tau, limited to +-winch_rate when
    that is positive: exactly (a clip) for the exact law, smoothly
    (winch_rate tanh(x / winch_rate), equal to first order) for the smooth one. A
    line whose winch_tau is 0 is ideal: it applies the target, its state kept still.
    The target lies in the band, so a state that starts in it stays in it; the
    applied tension is clipped into the band as well, so that the solver's round-off
    never takes it out (the band holds exactly, as for the ideal winch).

    **Returns:** (applied, rates), lists of four scalars (N, N/s).
    """
    tau, rate = taglines.winch_tau, taglines.winch_rate
    lag = tau > 0
    safe_tau = jnp.where(lag, tau, 1.0)
    limited = rate > 0
    safe_rate = jnp.where(limited, rate, 1.0)
    lo, hi = taglines.band
    applied, rates = [], []
    for i in range(4):
        r = (target[i] - state[i]) / safe_tau
        if smooth:
            capped = safe_rate * jnp.tanh(r / safe_rate)
        else:
            capped = jnp.clip(r, -safe_rate, safe_rate)
        r = jnp.where(limited, capped, r)
        held = taglines.enabled * into_band(state[i], lo[i], hi[i])
        applied.append(jnp.where(lag, held, target[i]))
        rates.append(jnp.where(lag, r, 0.0))
    return applied, rates


def tagline_law(taglines, outlets, p1, q, qd, smooth: bool, sharpness) -> TaglineForces:
    """MTAPS tension allocation: the intent of Eq. 24 within the band of Eq. 25.

    The demanded force on the ASPD along the theta axis (+x2) is -u_theta with
    u_theta = K theta1 + B theta1_dot, and along the psi axis (-y2) it is -u_psi with
    u_psi = K psi1 + B psi1_dot. Of each opposed pair (F and K for theta, N and S for
    psi), the line whose pull points the demanded way is raised above its minimum
    F_s - delta by |u| over its direction cosine on the axis; the other stays at the
    minimum. Each line is then clipped to [F_s - delta, F_s + delta] (Eq. 25). A line
    whose direction cosine falls below `MIN_DIRECTION_COSINE` is raised less, and not
    at all once it is on the wrong side of the ASPD.

    With `feedforward = 1`, u is offset by the net pull of the four lines at their
    minimum along each axis, so that this static force (which otherwise shifts the
    ASPD's equilibrium) is cancelled while the band allows.

    **Arguments:** `outlets` (4, 3) and `p1` (3,) in m, crane frame; `q`, `qd` the
    angles (rad) and rates (rad/s), of which the first two (theta1, psi1) are used.
    """
    cmd, app, dirs, force = tagline_components(
        taglines, [vec.of(outlets[i]) for i in range(4)], vec.of(p1), q, qd, smooth, sharpness
    )
    return TaglineForces(
        jnp.stack(cmd), jnp.stack(app), jnp.stack([vec.array(d) for d in dirs]), vec.array(force)
    )


def static_tagline_force(params):
    """N, the net pull (crane frame, (3,)) of the four lines at their minimum tension
    on the ASPD at rest (all angles zero), which shifts its equilibrium unless
    `feedforward = 1` cancels it."""
    dirs = rest_line_directions(params.crane, params.bodies.L1)
    return params.taglines.band[0] @ dirs


class OperatorForces(NamedTuple):
    commanded: jnp.ndarray  # (2,) N, [in-plane, out-of-plane], before the safe-force cap
    applied: jnp.ndarray  # (2,) N, within [0, safe_force], 0 when detached
    directions: jnp.ndarray  # (2, 3) unit vectors from the SBP's tip to the hands
    force: jnp.ndarray  # (3,) N, net operator force on the tip, crane frame


def _operator_pulls(operators, qd, m2, g):
    """The operators' pulls above taut before the ramp (N; in-plane, out-of-plane):
    -K_i m2 g theta2_dot and -K_o m2 g psi2_dot (Eq. 26)."""
    return [-gain * m2 * g * qd[2 + j] for j, gain in enumerate((operators.Ki, operators.Ko))]


def operator_demands(operators, qd, m2, g):
    """The operators' pulls above taut as their law demands them before the ramp (N,
    in-plane and out-of-plane; zero when detached): a command exceeds a level above
    taut exactly when this linear function of the rates does."""
    return [operators.enabled * d for d in _operator_pulls(operators, qd, m2, g)]


def operator_components(operators, hands, tip, qd, m2, g, smooth: bool, sharpness):
    """The operators' law on components (see `operator_law`): `hands` two 3-tuples,
    `tip` a 3-tuple, `qd` a sequence of four rates (theta2_dot and psi2_dot used)."""
    dirs = _unit_towards(hands, tip)
    taut = (operators.taut_in, operators.taut_out)
    safe = operators.safe_force
    on = operators.enabled
    commanded, applied = [], []
    for j, demand in enumerate(_operator_pulls(operators, qd, m2, g)):
        cmd = taut[j] + ramp(demand, smooth, sharpness)
        app = jnp.clip(cap(cmd, safe, smooth, sharpness), 0.0, safe)
        commanded.append(on * cmd)
        applied.append(on * app)
    force = vec.add(vec.scale(applied[0], dirs[0]), vec.scale(applied[1], dirs[1]))
    return commanded, applied, dirs, force


def operator_law(operators, hands, tip, qd, m2, g, smooth: bool, sharpness) -> OperatorForces:
    """The HMCLM operators' pull (Eq. 26), capped at the safe force.

    In-plane: F = delta_ix + K_i m2 g (-theta2_dot) while theta2_dot < 0, else delta_ix;
    out-of-plane likewise with K_o and psi2_dot. The in-plane operator stands on the
    +x2 side: theta2_dot < 0 is motion toward -x2, away from them, and their pull
    toward +x2 opposes it. The out-of-plane operator stands on the -y2 side: psi2_dot < 0
    is motion toward +y2 (Eq. 2), away from them. So each pull damps its motion.

    **Arguments:** `hands` (2, 3) and `tip` (3,) in m, crane frame; `qd` (4,) rad/s.
    """
    cmd, app, dirs, force = operator_components(
        operators, [vec.of(hands[j]) for j in range(2)], vec.of(tip), qd, m2, g, smooth, sharpness
    )
    return OperatorForces(
        jnp.stack(cmd), jnp.stack(app), jnp.stack([vec.array(d) for d in dirs]), vec.array(force)
    )


# --- operator safety (Eqs. 27 to 32, Table 1) ---

TABLE1 = {
    "mass": 80.0,  # kg, m_h
    "height": 1.76,  # m
    "mu": 0.6,  # ground friction coefficient
    "g": 9.8,  # m/s^2, as Table 1 gives
    "lean_deg": 26.0,  # psi_h, backward inclination
    "pull_deg": 10.0,  # theta_h, pull above the horizontal
    "L": 0.9,  # m, feet to centre of mass
    "H": 1.2,  # m, feet to the hands
    "safety_factor": 1.2,
}


def slip_limit(mass, mu, g, pull_deg):
    """Eq. 29: the largest pull without foot slip, mu m g / (cos theta_h + mu sin theta_h), N."""
    th = math.radians(pull_deg)
    return mu * mass * g / (math.cos(th) + mu * math.sin(th))


def tip_limit(mass, g, lean_deg, L, H):
    """Eq. 31: the largest pull without tipping over the feet, m g L tan psi_h / H, N.

    Eq. 30 as printed reads m g L sin psi <= F cos psi H, the reverse of the condition
    that Eq. 31 states (the moment of the pull must not exceed that of the weight);
    Eq. 31 is the physically right one.
    """
    ps = math.radians(lean_deg)
    return mass * g * L * math.sin(ps) / (H * math.cos(ps))


SAFETY_PLAUSIBLE = {
    "mass": (40.0, 150.0),  # kg, an adult operator, light to heavy
    "height": (1.4, 2.1),  # m
    "mu": (0.1, 1.2),  # wet steel deck to rubber soles on a dry, gritted one
    "g": (9.7, 9.9),  # m/s^2, Earth's surface, with margin
    "lean_deg": (5.0, 45.0),  # deg, a backward lean a person holds
    "pull_deg": (0.0, 45.0),  # deg, pull above the horizontal
    "L": (0.5, 1.3),  # m, feet to centre of mass of a standing or leaning adult
    "H": (0.6, 2.0),  # m, feet to hands
    "safety_factor": (1.0, 5.0),  # below 1 is no margin; above 5 leaves the operator little to do
}
"""Plausible range of each `safety` input (its units as in `TABLE1`): a value outside
it draws a warning (`safety_warnings`), refused under `--strict`."""


def safety_warnings(**overrides) -> list[str]:
    """One warning per `safety` input outside its plausible range (`SAFETY_PLAUSIBLE`)."""
    out = []
    for key, value in {**TABLE1, **overrides}.items():
        lo, hi = SAFETY_PLAUSIBLE[key]
        if not lo <= value <= hi:
            out.append(f"safety input {key} = {value:g} is outside its plausible range [{lo:g}, {hi:g}]; "
                       "check the value and its unit")
    return out


def safety(**overrides) -> dict:
    """Operator force limits (Eq. 32) from Table 1, with any value overridden.

    **Returns:** a dict with `slip_limit_N`, `tip_limit_N`, `safety_factor` and
    `safe_force_N` = min(slip, tip) / safety_factor (239 N from Table 1; the paper
    quotes "approximately 280 N").
    """
    unknown = set(overrides) - set(TABLE1)
    if unknown:
        raise ParameterError(f"unknown safety input(s) {sorted(unknown)}; known: {sorted(TABLE1)}")
    v = {**TABLE1, **overrides}
    for key, value in v.items():
        if not math.isfinite(value):
            raise ParameterError(f"safety input {key} = {value} must be finite")
    for key in ("mass", "g", "L", "H", "safety_factor"):
        if not v[key] > 0:
            raise ParameterError(f"safety input {key} = {v[key]} must be > 0")
    if not v["mu"] >= 0:
        raise ParameterError(f"safety input mu = {v['mu']} must be >= 0")
    for key in ("lean_deg", "pull_deg"):
        if not 0 < v[key] < 90:
            raise ParameterError(f"safety input {key} = {v[key]} deg must lie in (0, 90) deg")
    slip = slip_limit(v["mass"], v["mu"], v["g"], v["pull_deg"])
    tip = tip_limit(v["mass"], v["g"], v["lean_deg"], v["L"], v["H"])
    return {
        "slip_limit_N": slip,
        "tip_limit_N": tip,
        "safety_factor": v["safety_factor"],
        "safe_force_N": min(slip, tip) / v["safety_factor"],
    }


PAPER_SAFE_FORCE = 280.0
"""N, the paper's rounded operator force threshold (an option; the default is 239 N)."""
