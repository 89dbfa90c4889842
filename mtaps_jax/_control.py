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

# Lines (F, N, S, K) act on axes (theta, psi, psi, theta); each pulls toward +axis (+1)
# or -axis (-1), where the theta axis is +x2 and the psi axis is -y2 (Eq. 2).
_LINE_AXIS = (0, 1, 1, 0)
_LINE_SIDE = jnp.array([1.0, 1.0, -1.0, -1.0])
MIN_DIRECTION_COSINE = 0.05
"""Smallest direction cosine used in the allocation's division: a line nearly
perpendicular to its axis would otherwise ask for an unbounded tension (it saturates
at the band's top either way)."""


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


class TaglineForces(NamedTuple):
    commanded: jnp.ndarray  # (4,) N, before the band's clip
    applied: jnp.ndarray  # (4,) N, within [F_s - delta, F_s + delta], 0 when detached
    directions: jnp.ndarray  # (4, 3) unit vectors from P1 to each outlet, crane frame
    force: jnp.ndarray  # (3,) N, net tagline force on P1, crane frame


def tagline_law(taglines, outlets, p1, q, qd, smooth: bool, sharpness) -> TaglineForces:
    """MTAPS tension allocation: the intent of Eq. 24 within the band of Eq. 25.

    The demanded force on the ASPD along the theta axis (+x2) is -u_theta with
    u_theta = K theta1 + B theta1_dot, and along the psi axis (-y2) it is -u_psi with
    u_psi = K psi1 + B psi1_dot. Of each opposed pair (F and K for theta, N and S for
    psi), the line whose pull points the demanded way is raised above its minimum
    F_s - delta by |u| over its direction cosine on the axis; the other stays at the
    minimum. Each line is then clipped to [F_s - delta, F_s + delta] (Eq. 25).

    With `feedforward = 1`, u is offset by the net pull of the four lines at their
    minimum along each axis, so that this static force (which otherwise shifts the
    ASPD's equilibrium) is cancelled while the band allows.
    """
    r = outlets - p1
    dirs = r / jnp.linalg.norm(r, axis=-1, keepdims=True)
    axis_cos = jnp.stack([dirs[:, 0], -dirs[:, 1]], axis=-1)  # (4, 2): on theta, psi axes
    lo, hi = taglines.band
    static = (lo[:, None] * axis_cos).sum(0)  # (2,) N, net pull of the minimum tensions
    u = taglines.K * q[:2] + taglines.B * qd[:2] + taglines.feedforward * static
    idx = jnp.array(_LINE_AXIS)
    u_line = u[idx]
    cos_line = jnp.maximum(_LINE_SIDE * axis_cos[jnp.arange(4), idx], MIN_DIRECTION_COSINE)
    commanded = lo + ramp(-_LINE_SIDE * u_line, smooth, sharpness) / cos_line
    applied = jnp.clip(cap(commanded, hi, smooth, sharpness), lo, hi)
    on = taglines.enabled
    commanded, applied = on * commanded, on * applied
    return TaglineForces(commanded, applied, dirs, applied @ dirs)


def static_tagline_force(params):
    """N, the net pull (crane frame, (3,)) of the four lines at their minimum tension
    on the ASPD at rest (all angles zero), which shifts its equilibrium unless
    `feedforward = 1` cancels it."""
    from ._dynamics import fixed

    fx = fixed(params)
    p1 = fx.D - jnp.stack([0.0, 0.0, 1.0]) * params.bodies.L1
    r = fx.outlets - p1
    dirs = r / jnp.linalg.norm(r, axis=-1, keepdims=True)
    return params.taglines.band[0] @ dirs


class OperatorForces(NamedTuple):
    commanded: jnp.ndarray  # (2,) N, [in-plane, out-of-plane], before the safe-force cap
    applied: jnp.ndarray  # (2,) N, within [0, safe_force], 0 when detached
    directions: jnp.ndarray  # (2, 3) unit vectors from the SBP's tip to the hands
    force: jnp.ndarray  # (3,) N, net operator force on the tip, crane frame


def operator_law(operators, hands, tip, qd, m2, g, smooth: bool, sharpness) -> OperatorForces:
    """The HMCLM operators' pull (Eq. 26), capped at the safe force.

    In-plane: F = delta_ix + K_i m2 g (-theta2_dot) while theta2_dot < 0, else delta_ix;
    out-of-plane likewise with K_o and psi2_dot. The in-plane operator stands on the
    +x2 side: theta2_dot < 0 is motion toward -x2, away from them, and their pull
    toward +x2 opposes it. The out-of-plane operator stands on the -y2 side: psi2_dot < 0
    is motion toward +y2 (Eq. 2), away from them. So each pull damps its motion.
    """
    r = hands - tip
    dirs = r / jnp.linalg.norm(r, axis=-1, keepdims=True)
    gain = jnp.stack([operators.Ki, operators.Ko]) * m2 * g
    taut = jnp.stack([operators.taut_in, operators.taut_out])
    commanded = taut + ramp(-gain * qd[2:], smooth, sharpness)
    applied = jnp.clip(cap(commanded, operators.safe_force, smooth, sharpness), 0.0, operators.safe_force)
    on = operators.enabled
    commanded, applied = on * commanded, on * applied
    return OperatorForces(commanded, applied, dirs, applied @ dirs)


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


def safety(**overrides) -> dict:
    """Operator force limits (Eq. 32) from Table 1, with any value overridden.

    **Returns:** a dict with `slip_limit_N`, `tip_limit_N`, `safety_factor` and
    `safe_force_N` = min(slip, tip) / safety_factor (239 N from Table 1; the paper
    quotes "approximately 280 N").
    """
    unknown = set(overrides) - set(TABLE1)
    if unknown:
        from ._params import ParameterError

        raise ParameterError(f"unknown safety input(s) {sorted(unknown)}; known: {sorted(TABLE1)}")
    v = {**TABLE1, **overrides}
    for key in ("mass", "g", "L", "H", "safety_factor"):
        if not v[key] > 0:
            from ._params import ParameterError

            raise ParameterError(f"safety input {key} = {v[key]} must be > 0")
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
