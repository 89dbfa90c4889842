"""Parameters of the ship-crane-MTAPS-payload system, as frozen pytrees grouped by role.

Every quantity that may be identified or tuned is an array leaf (so `jax.vmap`,
`jax.grad` and `eqx.tree_at` reach it); flags that change the program are static.
All values are SI; angles are radians inside the package and degrees only at the
edges (files, command line), see `PARAMETERS`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, cast

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._errors import ParameterError
from ..sea.motion import SampledMotion, ShipMotion, TabulatedMotion
from .control import resisting_cosines
from .kinematics import rest_line_directions

LINE_NAMES = ("F", "N", "S", "K")
"""Tagline order used in every (4,) array: front arm F, right arm N, left arm S, boom K."""


class CraneGeometry(eqx.Module):
    """Boom and anti-sway arm geometry of the paper's Fig. 3 (Eqs. 3 to 7), and where
    the crane stands on the ship and the ship turns (Eq. 11).

    Lengths are measured along the boom from the crane-frame origin O2 (at the boom's
    foot) unless stated otherwise. The ship rolls about an axis through
    [0, 0, roll_axis_z] and pitches about one through [0, 0, pitch_axis_z] (ship
    frame, from its reference point O1); both zero is the paper's single rotation
    centre O1 (`model.kinematics.ship_origin`).
    """

    L_OD: Float[Array, ""]  # m, O2 to hoist-cable outlet D (Eq. 3)
    L_OE: Float[Array, ""]  # m, O2 to the root E of the front arm (Eq. 5)
    L_EF: Float[Array, ""]  # m, front arm E to its tagline outlet F (Eq. 5)
    L_OH: Float[Array, ""]  # m, O2 to the root H of the side arms (Eqs. 6, 7)
    L_HM: Float[Array, ""]  # m, side arm inner segment H to M, along the crane's y axis
    L_MN: Float[Array, ""]  # m, side arm outer segment M to N (and M to S)
    L_OK: Float[Array, ""]  # m, O2 to the boom tagline outlet K (Eq. 4)
    beta1: Float[Array, ""]  # rad, front arm below the horizontal (Eq. 5)
    beta2: Float[Array, ""]  # rad, tilt of each outer side-arm segment (Eqs. 6, 7)
    luff: Float[Array, ""]  # rad, luffing angle theta_2y of the boom above the horizontal
    slew: Float[Array, ""]  # rad, slewing angle theta_2z of the crane about the ship's z axis
    base_offset: Float[Array, "3"]  # m, [Lx, Ly, Lz]: O2 in the ship frame, from the ship's reference point O1
    roll_axis_z: Float[Array, ""]  # m, the ship's roll axis (parallel to x1) above O1
    pitch_axis_z: Float[Array, ""]  # m, the ship's pitch axis (parallel to y1, carried by the roll) above O1


class Bodies(eqx.Module):
    """ASPD (point mass on the hoist cable) and slender-beam payload (uniform rod)."""

    m1: Float[Array, ""]  # kg, ASPD mass, concentrated at the joint P1
    m2: Float[Array, ""]  # kg, SBP mass
    L1: Float[Array, ""]  # m, hoist cable length D to P1
    sbp_length: Float[Array, ""]  # m, SBP length l (a uniform beam)
    L2: Float[Array, ""]  # m, P1 to the SBP's centre of mass (l/2: hung by its end); lower tip at L2 + l/2
    joint_stiffness: Float[Array, ""]  # N m/rad, on (theta2 - theta1, psi2 - psi1)
    joint_damping: Float[Array, ""]  # N m s/rad, on the relative rates
    cable_damping: Float[Array, ""]  # N m s/rad, viscous damping of the cable's swing at D

    @property
    def inertia(self) -> Float[Array, ""]:
        """kg m^2, the SBP's moment of inertia about its centre of mass, m2 l^2 / 12."""
        return self.m2 * self.sbp_length**2 / 12.0

    @property
    def tip_distance(self) -> Float[Array, ""]:
        """m, from the joint P1 to the SBP's lower tip along its axis, L2 + l/2."""
        return self.L2 + 0.5 * self.sbp_length


class Taglines(eqx.Module):
    """The four anti-sway taglines, the MTAPS tension law (Eqs. 12, 24, 25) and the
    winches that apply it.

    The law's tension, clipped into the band, is the winch's target. An ideal winch
    (`winch_tau = winch_rate = 0`, the presets) applies it at once; a real one
    (`Params.winch_lag`) follows it as dT/dt = (target - T) / winch_tau, that rate
    limited to +-winch_rate when `winch_rate > 0` (docs/model.md, section 3).
    """

    enabled: Float[Array, ""]  # 1 attaches the taglines (controls mtaps, hmclm), 0 detaches them
    K: Float[Array, ""]  # N/rad, stiffness gain of Eq. 24
    B: Float[Array, ""]  # N s/rad, damping gain of Eq. 24
    pretension: Float[Array, "4"]  # N, F_is of Eq. 25, lines (F, N, S, K)
    threshold: Float[Array, "4"]  # N, delta_i of Eq. 25: band [F_s - delta, F_s + delta]
    feedforward: Float[Array, ""]  # 1 cancels the net pull of the lines at their minimum
    winch_tau: Float[Array, ""]  # s, first-order lag from the law's tension to the line's (0: ideal winch)
    winch_rate: Float[Array, ""]  # N/s, limit on the rate of each line's tension (0: unlimited)

    @property
    def band(self) -> tuple[Float[Array, "4"], Float[Array, "4"]]:
        """N, the lower and upper bounds of each line's tension (Eq. 25)."""
        return self.pretension - self.threshold, self.pretension + self.threshold


class Operators(eqx.Module):
    """Two deck operators pulling taglines on the SBP's lower end (HMCLM, Eq. 26)."""

    enabled: Float[Array, ""]  # 1 for control hmclm, else 0
    Ki: Float[Array, ""]  # s/rad, in-plane gain of Eq. 26 (force K_i m2 g |theta2_dot|)
    Ko: Float[Array, ""]  # s/rad, out-of-plane gain of Eq. 26
    taut_in: Float[Array, ""]  # N, delta_ix of Eq. 26: tension that keeps the line taut
    taut_out: Float[Array, ""]  # N, delta_oy of Eq. 26
    safe_force: Float[Array, ""]  # N, cap on each operator's pull (Eq. 32 over a safety factor)
    hand_in: Float[Array, "3"]  # m, in-plane operator's hands, ship frame
    hand_out: Float[Array, "3"]  # m, out-of-plane operator's hands, ship frame
    attach_from_tip: Float[Array, ""]  # m, the hand lines' attachment on the SBP, above its lower tip


class Params(eqx.Module):
    """Everything one simulation needs: the model's parameters, the sea and the control.

    `smooth` (static) selects the smooth form of the control laws, with `sharpness`
    (N) setting how closely it follows the exact, switching law; the exact law
    (`smooth=False`) is for evaluation, the smooth one for gradients.
    `rigid_clamp` (static) replaces the ASPD-SBP joint by a rigid clamp
    (theta2 = theta1, psi2 = psi1): the infinitely stiff limit, without its fast mode.
    `winch_lag` (static) gives the state the four lines' applied tensions, so that
    the winches lag (`Taglines.winch_tau`, `winch_rate`); `set_param` sets it when
    either is set (True when any is non-zero), and without it both must be 0, which
    is the ideal winch exactly.
    """

    crane: CraneGeometry
    bodies: Bodies
    taglines: Taglines
    operators: Operators
    sea: ShipMotion | SampledMotion | TabulatedMotion  # or anything with motion(t), sea/motion.py
    g: Float[Array, ""]  # m/s^2, gravitational acceleration
    sharpness: Float[Array, ""]  # N, width of the smooth switches (used when smooth=True)
    smooth: bool = eqx.field(static=True, default=False)
    rigid_clamp: bool = eqx.field(static=True, default=False)
    winch_lag: bool = eqx.field(static=True, default=False)


def as_params(**groups) -> Params:
    """Build `Params`, converting every leaf to a float64 array."""
    p = Params(**groups)
    is_vector = lambda x: isinstance(x, (list, tuple))  # noqa: E731
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), p, is_leaf=is_vector)


# --- names, units and accepted ranges, shared by the command line, files and validation ---


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One named parameter: where it lives in `Params`, its unit and accepted range."""

    name: str
    path: str  # dotted attribute path in Params
    index: int | None  # element of a vector leaf, or None
    unit: str  # unit at the edges (deg for angles)
    kind: str  # positive | nonneg | flag | real
    doc: str
    plausible: tuple[str, float, float] = ("times", 0.1, 10.0)
    """(rule, lo, hi): the plausible range beside the hard one (`kind`), see
    `plausible_range`. `times`: lo to hi times the preset's value; `abs`: lo to hi in
    edge units; `crane`: lo to hi times the preset's boom length L_OD (positions);
    `law`: a control gain's range from the closed loop (`gain_range`), 0 (off) besides."""

    @property
    def is_angle(self) -> bool:
        return self.unit == "deg"

    def get(self, params: Params) -> Array:
        leaf = _getpath(params, self.path)
        return leaf if self.index is None else leaf[self.index]

    def to_edge(self, value: float) -> float:
        """Internal SI value to the value shown at the edges (degrees for angles)."""
        return math.degrees(value) if self.is_angle else value

    def from_edge(self, value: float) -> float:
        return math.radians(value) if self.is_angle else value


def _getpath(tree, path: str) -> Any:
    for attr in path.split("."):
        tree = getattr(tree, attr)
    return tree


# Plausible ranges: a value outside them is accepted (within the hard range) with a
# warning naming it, and refused under --strict. Sizes span a factor of 5 either way
# of the preset (a rig between the prototype and beyond the full-scale crane); the
# joint's and cable's stiffness and damping, poorly known, two decades; gains from 0
# (off) or within the range the closed loop gives them (`gain_range`); angles and g are
# absolute.
_SIZE = ("times", 0.2, 5.0)
_MASS = ("times", 0.1, 10.0)
_LOOSE = ("times", 0.01, 100.0)
_GAIN = ("law", 0.0, 0.0)
_OFFSET = ("crane", -10.0, 10.0)
_ARM_ANGLE = ("abs", 0.0, 60.0)

_SPECS = [
    # symbol, path, index, unit, kind, doc, plausible
    ("m1", "bodies.m1", None, "kg", "positive", "ASPD mass", _MASS),
    ("m2", "bodies.m2", None, "kg", "positive", "SBP mass", _MASS),
    ("L1", "bodies.L1", None, "m", "positive", "hoist cable length", _SIZE),
    ("sbp_length", "bodies.sbp_length", None, "m", "positive", "SBP length", _SIZE),
    ("L2", "bodies.L2", None, "m", "positive", "joint P1 to the SBP's centre of mass", _SIZE),
    ("joint_stiffness", "bodies.joint_stiffness", None, "N m/rad", "nonneg", "ASPD-SBP joint stiffness", _LOOSE),
    ("joint_damping", "bodies.joint_damping", None, "N m s/rad", "nonneg", "ASPD-SBP joint damping", _LOOSE),
    ("cable_damping", "bodies.cable_damping", None, "N m s/rad", "nonneg", "cable swing damping at D", _LOOSE),
    ("L_OD", "crane.L_OD", None, "m", "positive", "boom foot to hoist outlet D", _SIZE),
    ("L_OE", "crane.L_OE", None, "m", "positive", "boom foot to front arm root E", _SIZE),
    ("L_EF", "crane.L_EF", None, "m", "positive", "front arm length", _SIZE),
    ("L_OH", "crane.L_OH", None, "m", "positive", "boom foot to side arms' root H", _SIZE),
    ("L_HM", "crane.L_HM", None, "m", "positive", "side arm inner segment", _SIZE),
    ("L_MN", "crane.L_MN", None, "m", "positive", "side arm outer segment", _SIZE),
    ("L_OK", "crane.L_OK", None, "m", "positive", "boom foot to boom tagline outlet K", _SIZE),
    ("beta1", "crane.beta1", None, "deg", "real", "front arm below the horizontal", _ARM_ANGLE),
    ("beta2", "crane.beta2", None, "deg", "real", "side arms' outer segment tilt", _ARM_ANGLE),
    ("theta2y", "crane.luff", None, "deg", "real", "luffing angle", ("abs", 10.0, 85.0)),
    ("theta2z", "crane.slew", None, "deg", "real", "slewing angle", ("abs", -180.0, 180.0)),
    ("Lx", "crane.base_offset", 0, "m", "real", "crane base from the ship's reference point O1, ship x", _OFFSET),
    ("Ly", "crane.base_offset", 1, "m", "real", "crane base from the ship's reference point O1, ship y", _OFFSET),
    ("Lz", "crane.base_offset", 2, "m", "real", "crane base from the ship's reference point O1, ship z", _OFFSET),
    ("roll_axis_z", "crane.roll_axis_z", None, "m", "real", "ship's roll axis above O1", _OFFSET),
    ("pitch_axis_z", "crane.pitch_axis_z", None, "m", "real", "ship's pitch axis above O1", _OFFSET),
    ("K", "taglines.K", None, "N/rad", "nonneg", "MTAPS stiffness gain (Eq. 24)", _GAIN),
    ("B", "taglines.B", None, "N s/rad", "nonneg", "MTAPS damping gain (Eq. 24)", _GAIN),
    ("feedforward", "taglines.feedforward", None, "1", "flag", "cancel the lines' net static pull", ("abs", 0.0, 1.0)),
    # A tagline winch's response: an ideal one (0) to a sluggish 2 s; rates to 1 MN/s.
    ("winch_tau", "taglines.winch_tau", None, "s", "nonneg", "tagline winches' lag time constant (0: ideal)",
     ("abs", 0.0, 2.0)),
    ("winch_rate", "taglines.winch_rate", None, "N/s", "nonneg", "tagline winches' tension rate limit (0: unlimited)",
     ("abs", 0.0, 1e6)),
] + [
    (f"F_s_{n}", "taglines.pretension", i, "N", "positive", f"pretension of line {n} (Eq. 25)", _MASS)
    for i, n in enumerate(LINE_NAMES)
] + [
    (f"delta_{n}", "taglines.threshold", i, "N", "nonneg", f"tension threshold of line {n} (Eq. 25)", ("times", 0.0, 10.0))
    for i, n in enumerate(LINE_NAMES)
] + [
    ("Ki", "operators.Ki", None, "s/rad", "nonneg", "in-plane operator gain (Eq. 26)", _GAIN),
    ("Ko", "operators.Ko", None, "s/rad", "nonneg", "out-of-plane operator gain (Eq. 26)", _GAIN),
    ("delta_ix", "operators.taut_in", None, "N", "nonneg", "in-plane operator's taut tension", ("times", 0.0, 100.0)),
    ("delta_oy", "operators.taut_out", None, "N", "nonneg", "out-of-plane operator's taut tension", ("times", 0.0, 100.0)),
    # One person's pull: Table 1's limits lie near 240 to 290 N; 1 kN is beyond any.
    ("safe_force", "operators.safe_force", None, "N", "positive", "cap on an operator's pull", ("abs", 20.0, 1000.0)),
    ("attach_from_tip", "operators.attach_from_tip", None, "m", "nonneg", "hand lines' attachment above the SBP's tip",
     ("crane", 0.0, 5.0)),
] + [
    (f"hand_{who}_{ax}", f"operators.hand_{who}", i, "m", "real", f"{who}-plane operator's hands, ship {ax}", _OFFSET)
    for who in ("in", "out")
    for i, ax in enumerate("xyz")
] + [
    # Earth's surface: 9.78 m/s^2 at the equator to 9.83 at the poles, with margin.
    ("g", "g", None, "m/s^2", "positive", "gravitational acceleration", ("abs", 9.7, 9.9)),
    ("sharpness", "sharpness", None, "N", "positive", "width of the smooth control switches", _LOOSE),
]

PARAMETERS: dict[str, ParamSpec] = {s[0]: ParamSpec(*s) for s in _SPECS}
"""Every named parameter, keyed by the paper's symbol where it has one."""

_RANGES = {
    "positive": ("> 0", lambda v: v > 0),
    "nonneg": (">= 0", lambda v: v >= 0),
    "flag": ("0 or 1", lambda v: (v == 0) | (v == 1)),
    "real": ("finite", lambda v: v == v),
}


def hard_range_text(name: str) -> str:
    """The hard range of parameter `name` in words (`> 0`, `>= 0`, `0 or 1`, `finite`):
    outside it `check_params` refuses the value."""
    return _RANGES[_resolve(name).kind][0]


SATURATING_SWAY_DEG = 0.01
"""deg: a law that spends its whole band (or an operator's whole pull) on a sway of a
hundredth of a degree is implausible, a gain too stiff by orders of magnitude (a unit
slip: N/deg for N/rad, N for kN); the tuned tables' stiffest row needs 0.05 deg."""
WEAKEST_SWAY_DEG = 60.0
"""deg: a tension law that cannot span its band at the model's limit of validity
(|psi| trusted to 60 deg, `analysis.metrics.MAX_PSI_DEG`) does nothing a lift would
notice."""
TIME_CONSTANT_PERIODS = (0.01, 10.0)
"""B / K, the law's time constant, in periods of the pendulum: below a hundredth of a
period its damping term is under 6 % of its stiffness term at the pendulum's frequency
(the law is a spring that damps nothing); above 10 periods its stiffness is under 2 %
of its damping (K does nothing; give K = 0 for a pure damper)."""


def pendulum_period(params: Params) -> np.ndarray:
    """s, the swing's period as a simple pendulum from the hoist outlet to the SBP's
    centre of mass, 2 pi sqrt((L1 + L2) / g): 4.26 s at full scale, 2.71 s on the
    prototype, within 3 % of the linearised model's uncontrolled mode (4.22 s, 2.63 s,
    `analysis.linear.modes`); an array of the batch's shape."""
    b = params.bodies
    return 2 * np.pi * np.sqrt((np.asarray(b.L1) + np.asarray(b.L2)) / np.asarray(params.g))


def gain_range(name: str, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """The plausible range of the gain `name` (K, B, Ki, Ko; SI) for the system
    `params`, from the closed loop rather than from the preset's value (besides 0, off,
    always plausible); arrays of the batch's shape.

    With T the pendulum's period (`pendulum_period`), w = 2 pi / T, 2 delta a line's
    band width (Eq. 25: the raised line spans F_s - delta to F_s + delta) and the sways
    theta_lo = `SATURATING_SWAY_DEG`, theta_hi = `WEAKEST_SWAY_DEG` (rad):

    - K (N/rad): from 2 delta / theta_hi (the band spanned only at the model's limit)
      to 2 delta / theta_lo (the band spent on a hundredth of a degree); the narrowest
      line's band for the lower bound, the widest's for the upper.
    - B (N s/rad): the damping term B w theta against the same band at the same sways
      (K's range times T / 2 pi), and, where K > 0, the time constant B / K within
      `TIME_CONSTANT_PERIODS` of T: the narrower of the two.
    - Ki, Ko (s/rad; Eq. 26's pull Ki m2 g |theta2_dot|): at most the gain whose pull
      at the pendulum's frequency reaches the safe force above the taut tension at
      theta_lo; no lower bound, since an operator who pulls little is a person's
      choice, not a slip of units.
    """
    T = pendulum_period(params)
    w = 2 * np.pi / T
    lo_rad, hi_rad = math.radians(SATURATING_SWAY_DEG), math.radians(WEAKEST_SWAY_DEG)
    width = 2 * np.asarray(params.taglines.threshold)
    k_lo, k_hi = width.min(axis=-1) / hi_rad, width.max(axis=-1) / lo_rad
    if name == "K":
        return k_lo, k_hi
    if name == "B":
        K = np.asarray(params.taglines.K)
        t_lo, t_hi = (f * T for f in TIME_CONSTANT_PERIODS)
        lo = np.where(K > 0, np.maximum(k_lo / w, t_lo * K), k_lo / w)
        hi = np.where(K > 0, np.minimum(k_hi / w, t_hi * K), k_hi / w)
        return lo, np.maximum(lo, hi)
    ops = params.operators
    taut = ops.taut_in if name == "Ki" else ops.taut_out
    margin = np.maximum(np.asarray(ops.safe_force) - np.asarray(taut), 0.0)
    weight = np.asarray(params.bodies.m2) * np.asarray(params.g)
    return np.zeros_like(T), margin / (weight * w * lo_rad)


def plausible_range(name: str, reference: Params) -> tuple[float, float]:
    """The plausible range of parameter `name` (edge units, degrees for angles),
    `(lo, hi)`, for a system whose preset is `reference` (e.g. `preset("prototype")`):
    sizes, masses, stiffnesses, dampings and gains scale with the preset's value;
    positions with its boom length L_OD; angles, g and the operator's force cap are
    absolute; the control gains follow from the closed loop of `reference` (its band,
    pendulum and safe force: `gain_range`), 0 (off) besides (`ParamSpec.plausible`). A value outside it is accepted within the hard
    range (`check_params`) but draws a warning (`plausibility_warnings`); a search
    (multi-start, tuning) may draw within it."""
    spec = _resolve(name)
    rule, lo, hi = spec.plausible
    if rule == "abs":
        return float(lo), float(hi)
    if rule == "law":
        glo, ghi = gain_range(name, reference)
        return float(np.min(glo)), float(np.max(ghi))
    if rule == "crane":
        size = float(np.max(np.asarray(reference.crane.L_OD)))
        return lo * size, hi * size
    ref = spec.to_edge(float(np.max(np.abs(np.asarray(_values(spec, reference))))))
    return lo * ref, hi * ref


def _describe_plausible(spec: ParamSpec, reference: Params) -> str:
    rule, lo, hi = spec.plausible
    if rule == "abs":
        return "absolute"
    if rule == "law":
        return {"K": f"0 (off), or the tension band 2 delta spanned between {SATURATING_SWAY_DEG:g} and "
                     f"{WEAKEST_SWAY_DEG:g} deg of sway",
                "B": f"0 (off), or B times the pendulum's angular frequency against the band between "
                     f"{SATURATING_SWAY_DEG:g} and {WEAKEST_SWAY_DEG:g} deg of sway, and B / K within "
                     f"{TIME_CONSTANT_PERIODS[0]:g} T to {TIME_CONSTANT_PERIODS[1]:g} T, T = "
                     f"{float(np.max(pendulum_period(reference))):.3g} s the pendulum's period"}.get(
            spec.name, f"0 to the gain whose pull reaches the safe force at {SATURATING_SWAY_DEG:g} deg of sway "
                       "at the pendulum's period")
    if rule == "crane":
        return f"{lo:g} to {hi:g} times the preset's L_OD {float(reference.crane.L_OD):g} m"
    ref = spec.to_edge(float(np.max(np.abs(np.asarray(_values(spec, reference))))))
    return f"{lo:g} to {hi:g} times the preset's {ref:g} {spec.unit}"


def plausibility_warnings(params: Params, reference: Params, names=None) -> list[str]:
    """One warning per parameter of `params` (a single one or a stacked batch) outside
    its plausible range (`plausible_range` for the preset `reference`; a gain's for
    `params`' own closed loop, `gain_range`, where 0 is off), naming the value, the
    range and the rule; `names` restricts the check (default: all)."""
    out = []
    for name in names or PARAMETERS:
        spec = _resolve(name)
        v = np.vectorize(spec.to_edge, otypes=[float])(np.asarray(_values(spec, params)))
        law = spec.plausible[0] == "law"
        if law:  # the run's own closed loop, lane by lane; 0 is off
            lo, hi = np.broadcast_arrays(*gain_range(name, params), v)[:2]
        else:
            lo, hi = (np.full(v.shape, b) for b in plausible_range(name, reference))
        # a relative margin, so that a preset's own value on a bound stays inside
        tol = PLAUSIBLE_RTOL * np.maximum(np.maximum(abs(lo), abs(hi)), 1e-300)
        bad = ((v < lo - tol) | (v > hi + tol)) & ~(law & (v == 0))
        if np.any(bad):
            i = int(np.argmax(np.ravel(bad)))
            first, lo1, hi1 = (float(np.ravel(a)[i]) for a in (v, lo, hi))
            many = f" ({int(np.count_nonzero(bad))} of {bad.size} runs)" if bad.size > 1 else ""
            out.append(
                f"parameter {name} = {first:g} {spec.unit} is outside its plausible range [{lo1:g}, {hi1:g}] "
                f"{spec.unit} ({_describe_plausible(spec, params if law else reference)}){many}; check the value "
                f"and its unit ({spec.doc})"
            )
    return out


PLAUSIBLE_RTOL = 1e-9
"""Relative margin on a plausible bound: float rounding of a preset's own value (an
angle through radians) never puts it outside."""


CLAMP_FLAG = "rigid_clamp"
"""The name `set_param` (and `--set`) takes for the static flag `Params.rigid_clamp`."""


def _resolve(name: str) -> ParamSpec:
    try:
        return PARAMETERS[name]
    except KeyError:
        known = ", ".join(PARAMETERS)
        raise ParameterError(
            f"unknown parameter {name!r}; known parameters: {known}; and {CLAMP_FLAG} (1 rigid clamp, 0 elastic joint)"
        ) from None


def _set_clamp(params: Params, value) -> Params:
    """`params` with the rigid clamp (value 1) or the elastic joint (value 0)."""
    if isinstance(value, bool):
        value = int(value)
    if not isinstance(value, (int, float)) or value not in (0, 1):
        raise ParameterError(
            f"{CLAMP_FLAG} must be 0 (the elastic joint) or 1 (the rigid clamp), got {value!r}; it is a static "
            "flag, one value for a whole batch"
        )
    return dataclasses.replace(params, rigid_clamp=bool(value))


def set_param(params: Params, name: str, value: ArrayLike, *, edge_units: bool = True) -> Params:
    """Return `params` with parameter `name` set to `value`.

    `value` is in the edge units of `PARAMETERS[name]` (degrees for angles) unless
    `edge_units=False`. `value` may be an array (one value per element of a batch) or
    a traced value (inside `jax.grad`). `F_s` and `delta` set all four lines at once.
    Setting `sbp_length` of a uniform beam hung by its end (L2 = l/2) keeps it so (L2
    follows). `rigid_clamp` (0 or 1, a plain number: it is the static flag
    `Params.rigid_clamp`, not a parameter of `PARAMETERS`) switches between the rigid
    clamp and the elastic joint (`--set rigid_clamp=0`).
    """
    if name == CLAMP_FLAG:
        return _set_clamp(params, value)
    if name in ("F_s", "delta"):
        for n in LINE_NAMES:
            params = set_param(params, f"{name}_{n}", value, edge_units=edge_units)
        return params
    spec = _resolve(name)
    if isinstance(value, (int, float)):
        v = spec.from_edge(float(value)) if edge_units else float(value)
    else:  # an array or a traced value, for batches and gradients
        v = jnp.asarray(value)
        v = jnp.radians(v) if edge_units and spec.is_angle else v
    if name == "sbp_length":
        b = params.bodies
        uniform = jnp.isclose(b.L2, 0.5 * b.sbp_length)
        params = eqx.tree_at(lambda p: p.bodies.L2, params, jnp.where(uniform, 0.5 * v, b.L2).astype(b.L2.dtype))
    where = lambda p: _getpath(p, spec.path)  # noqa: E731
    leaf = where(params)
    new = jnp.full_like(leaf, v) if spec.index is None else leaf.at[..., spec.index].set(v)
    params = eqx.tree_at(where, params, new)
    if name in WINCH_NAMES and _is_concrete(params.taglines):
        tl = params.taglines
        lag = bool(np.any(np.asarray(tl.winch_tau) > 0) or np.any(np.asarray(tl.winch_rate) > 0))
        params = dataclasses.replace(params, winch_lag=lag)
    return params


def set_params(params: Params, values, *, edge_units: bool = True) -> Params:
    """`params` with each of `values` (a mapping or (name, value) pairs, set in their
    order: a later one wins where two touch one leaf, as `sbp_length` and `L2` do)
    set by `set_param`."""
    for name, v in (values.items() if hasattr(values, "items") else values):
        params = set_param(params, name, v, edge_units=edge_units)
    return params


WINCH_NAMES = ("winch_tau", "winch_rate")
"""The winch's parameters: setting either (concretely) with `set_param` switches the
static `Params.winch_lag` on when any is non-zero and off when both are 0."""


def param_table(params: Params) -> dict[str, dict]:
    """Every named parameter with its value (edge units) and unit, for `mtaps params`."""
    return {
        name: {"value": spec.to_edge(float(spec.get(params))), "unit": spec.unit, "doc": spec.doc}
        for name, spec in PARAMETERS.items()
    }


def _is_concrete(tree) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def _values(spec: ParamSpec, params: Params, xp=np):
    leaf = xp.asarray(_getpath(params, spec.path))
    return leaf if spec.index is None else leaf[..., spec.index]


def _where(bad, batch_shape) -> str:
    if not batch_shape:
        return ""
    idx = tuple(int(i) for i in np.argwhere(np.broadcast_to(bad, batch_shape))[0])
    return f" (batch element {idx[0] if len(idx) == 1 else idx})"


def line_sides_at_rest(params: Params):
    """Each line's direction cosine on its axis with the ASPD at rest (angles zero):
    positive when the line is on the side from which it resists the sway (F ahead of
    P1 along x2, K behind it, N on the -y2 side, S on the +y2 side). Shape (..., 4)."""
    return resisting_cosines(rest_line_directions(params.crane, params.bodies.L1))


def check_params(params: Params) -> Params:
    """Raise `ParameterError` naming the first parameter outside its accepted range.

    Also checks what no single range can: the band of Eq. 25 must not reach below zero
    (a tagline cannot push), L2 must lie on the SBP, each tagline's outlet must lie on
    the side of the ASPD from which it resists the sway, and the sea's periods must be
    positive. Works on a single `Params` or a stacked batch (naming the first bad
    element). Does nothing on traced values (inside `jit`): call it before compiling;
    `simulate` does so when its arguments are concrete, and checks the ranges again
    at run time (`range_violation`) when they are traced. Returns `params`.
    """
    if not _is_concrete(params):
        return params
    batch = np.shape(params.bodies.m1)
    for leaf_path, leaf in jax.tree_util.tree_leaves_with_path(params):
        a = np.asarray(leaf)
        if not np.all(np.isfinite(a)):
            where = jax.tree_util.keystr(leaf_path)
            raise ParameterError(
                f"parameter {where} is not finite ({np.count_nonzero(~np.isfinite(a))} of {a.size} "
                "values are NaN or infinite); give finite values"
            )
    for spec in PARAMETERS.values():
        v = _values(spec, params)
        text, ok = _RANGES[spec.kind]
        bad = ~ok(v)
        if np.any(bad):
            first = float(np.asarray(v)[np.unravel_index(np.argmax(bad), np.shape(v))]) if np.ndim(v) else float(v)
            raise ParameterError(
                f"parameter {spec.name} = {spec.to_edge(first):g} {spec.unit} is out of range{_where(bad, batch)}; "
                f"it must be {text} ({spec.doc})"
            )
    tl = params.taglines
    fs, dl = np.asarray(tl.pretension), np.asarray(tl.threshold)
    for i, n in enumerate(LINE_NAMES):
        bad = dl[..., i] > fs[..., i]
        if np.any(bad):
            k = np.unravel_index(np.argmax(bad), bad.shape) if bad.ndim else ()
            raise ParameterError(
                f"tension band of line {n} is inverted{_where(bad, batch)}: delta_{n} = {dl[..., i][k]:g} N "
                f"exceeds F_s_{n} = {fs[..., i][k]:g} N, so its lower bound F_s - delta would be negative; "
                f"use 0 <= delta_{n} <= F_s_{n}"
            )
    tau, rate = np.asarray(tl.winch_tau), np.asarray(tl.winch_rate)
    bad = (rate > 0) & ~(tau > 0)
    if np.any(bad):
        raise ParameterError(
            f"parameter winch_rate > 0 needs winch_tau > 0{_where(bad, batch)}: a rate limit alone would switch "
            "the tension at an infinite rate; give the winch's lag time constant winch_tau (s) too"
        )
    bad = ((tau > 0) | (rate > 0)) & (not params.winch_lag)
    if np.any(bad):
        raise ParameterError(
            f"parameter winch_tau or winch_rate is non-zero{_where(bad, batch)} but the state carries no winch "
            "(Params.winch_lag is False); set them with mtaps_jax.set_param (or --set), which switches it on"
        )
    b = params.bodies
    bad = np.asarray(b.L2) > np.asarray(b.sbp_length)
    if np.any(bad):
        raise ParameterError(
            f"parameter L2 exceeds sbp_length{_where(bad, batch)}; the centre of mass must lie "
            "within the SBP's length below the joint (0 < L2 <= sbp_length)"
        )
    bad = np.asarray(params.operators.attach_from_tip) > np.asarray(b.sbp_length)
    if np.any(bad):
        raise ParameterError(
            f"parameter attach_from_tip exceeds sbp_length{_where(bad, batch)}; the hand lines "
            "attach on the SBP (0 <= attach_from_tip <= sbp_length)"
        )
    sides = np.asarray(line_sides_at_rest(params))
    for i, n in enumerate(LINE_NAMES):
        bad = sides[..., i] <= 0
        if np.any(bad):
            where = {"F": "ahead of (+x2)", "K": "behind (-x2)", "N": "on the -y2 side of", "S": "on the +y2 side of"}[n]
            raise ParameterError(
                f"tagline outlet {n} is on the wrong side of the ASPD at rest{_where(bad, batch)}: it must lie "
                f"{where} P1 to resist the sway; change the crane geometry (L_OK, L_OE, L_EF, beta1, "
                "L_HM, L_MN, theta2y) or L1"
            )
    params.sea.check()
    return params


def range_violation(params: Params):
    """A traced boolean: True when any parameter is non-finite or outside its range, a
    band is inverted, an outlet is on the wrong side or the sea is malformed (the
    run-time counterpart of `check_params`, for use under `jit`)."""
    bad = jnp.zeros((), dtype=bool)
    for leaf in jax.tree_util.tree_leaves(params):
        bad = bad | ~jnp.all(jnp.isfinite(leaf))
    sea = cast(Any, params.sea)  # told apart by its fields, as any motion(t) object may be
    if hasattr(sea, "period"):
        bad = bad | jnp.any(sea.period <= 0)
    elif hasattr(sea, "step"):
        bad = bad | jnp.any(sea.step <= 0)
    else:
        bad = bad | jnp.any(jnp.diff(sea.times, axis=-1) <= 0)
    for spec in PARAMETERS.values():
        bad = bad | jnp.any(~_RANGES[spec.kind][1](_values(spec, params, jnp)))
    bad = bad | jnp.any(params.taglines.threshold > params.taglines.pretension)
    tl = params.taglines
    bad = bad | jnp.any((tl.winch_rate > 0) & ~(tl.winch_tau > 0))
    if not params.winch_lag:
        bad = bad | jnp.any((tl.winch_tau > 0) | (tl.winch_rate > 0))
    bad = bad | jnp.any(params.bodies.L2 > params.bodies.sbp_length)
    bad = bad | jnp.any(params.operators.attach_from_tip > params.bodies.sbp_length)
    return bad | jnp.any(line_sides_at_rest(params) <= 0)
