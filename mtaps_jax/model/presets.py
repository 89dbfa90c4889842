"""Presets: the paper's full-scale crane and 1:4 prototype, its sea states and the
three controls.

Values the paper gives are marked (paper); every other value is an assumption of
this project (assumed), listed in docs/presets.md with its reasoning.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .._errors import ParameterError, require_x64
from ..sea.motion import sinusoids
from ..sea.states import SEAS, motion, parse_sea
from .control import safety
from .kinematics import crane_to_ship, hoist_outlet
from .params import Bodies, CraneGeometry, Operators, Params, Taglines, as_params, set_param

G = 9.81  # m/s^2, standard gravity for the simulations (Table 1's safety figures use 9.8)
PRETENSION_FRACTION = 0.25  # F_s = 0.25 m2 g for every line
THRESHOLD_FRACTION = 0.20  # delta = 0.2 m2 g: band 0.05 to 0.45 m2 g
PULL_ANGLE_DEG = 10.0  # theta_h of Table 1: the operators' lines rise 10 deg to the SBP's tip
RIGID_CLAMP = True
"""Both presets clamp the SBP rigidly to the ASPD (the paper's Assumption 2; Table 2's
stiffness profile has its lowest cost there, docs/presets.md, "Clamp"). Their
joint_stiffness and joint_damping are the elastic joint's, used with
`set_param(p, "rigid_clamp", 0)` (`--set rigid_clamp=0`)."""

_D = math.radians


def _preset_values(name):
    if name == "full-scale":
        crane = dict(
            L_OD=7.6, L_OE=8.4, L_EF=4.0, L_OH=8.0, L_HM=2.0, L_MN=2.0,  # (paper)
            L_OK=5.0,  # (assumed) K below the boom's tip, near P1's height
            beta1=_D(20.0), beta2=_D(20.0),  # (paper)
            luff=_D(60.0),  # (assumed)
            slew=0.0,  # (assumed)
            base_offset=[0.0, 0.0, 5.0],  # (assumed) boom foot 5 m above the rotation centre
            roll_axis_z=0.0, pitch_axis_z=0.0,  # (assumed) one rotation centre, O1
        )
        bodies = dict(
            m1=300.0,  # (assumed) the prototype's ASPD-to-SBP mass ratio of 1/2
            m2=600.0, L1=2.0, sbp_length=5.0,  # (paper)
            L2=2.5,  # uniform beam
            # The joint, used with rigid_clamp=False: the prototype's by similarity, equal
            # kappa = k / (m2 g L2) (81.5) and equal joint damping ratio
            # c / (2 sqrt(k I_rel)) (0.0305), docs/presets.md.
            joint_stiffness=1.2e6,  # (assumed) 5000 x 240, the ratio of m2 g L2
            joint_damping=1.66e3,  # (assumed)
            cable_damping=51.2,  # (assumed) Froude-scaled by 4^4.5
        )
        gains = dict(K=6.4e4, B=4.8e3)  # (assumed) see docs/presets.md
        ops = dict(Ki=0.5, Ko=0.5, taut=20.0, reach=4.0)  # (assumed)
    elif name == "prototype":
        crane = dict(
            L_OD=1.9, L_OE=2.1, L_OH=2.0,  # (assumed) the full-scale boom at 1:4
            L_EF=1.0, L_HM=0.5, L_MN=0.5,  # (paper) each anti-sway arm 1 m
            L_OK=0.8,  # (assumed)
            beta1=_D(20.0), beta2=_D(20.0),  # (assumed) as at full scale
            luff=_D(60.0),  # (assumed)
            slew=0.0,
            base_offset=[0.0, 0.0, 0.3],  # (assumed) crane foot above the platform's centre
            roll_axis_z=-0.49, pitch_axis_z=3.55,  # (Table 2 fit) docs/presets.md
        )
        bodies = dict(
            m1=5.0, m2=10.0, L1=1.2,  # (paper)
            sbp_length=1.25,  # (assumed) the full-scale 5 m at 1:4
            L2=0.625,
            # The joint, used with rigid_clamp=False (Table 2 bounds it from below only).
            joint_stiffness=5000.0,  # (assumed) above the Table 2 profile's bound, 1,700 at 95 %
            joint_damping=5.0,  # (assumed)
            cable_damping=10.0,  # (assumed) 5 % of critical; Table 2 asks for >= 3
        )
        gains = dict(K=1800.0, B=150.0)  # (Table 2 fit: K; B assumed, the design value)
        ops = dict(Ki=0.25, Ko=0.25, taut=0.5, reach=1.0)  # (assumed)
    else:
        raise ParameterError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return crane, bodies, gains, ops


def hands(crane: CraneGeometry, bodies: Bodies, reach: float):
    """The operators' hands (ship frame, m): `reach` m from the SBP's tip at rest, on
    the sides where Eq. 26 damps (in-plane on +x2, out-of-plane on -y2), their lines
    rising `PULL_ANGLE_DEG` (Table 1's 10 deg) to the tip."""
    tip0 = hoist_outlet(crane) - jnp.array([0.0, 0.0, bodies.L1 + bodies.L2 + 0.5 * bodies.sbp_length])
    th = math.radians(PULL_ANGLE_DEG)
    hand_in = crane_to_ship(crane, tip0 + reach * jnp.array([math.cos(th), 0.0, -math.sin(th)]))
    hand_out = crane_to_ship(crane, tip0 + reach * jnp.array([0.0, -math.cos(th), -math.sin(th)]))
    return hand_in, hand_out


def preset(name: str = "prototype", sea="stewart-table2", control: str = "mtaps", *,
           duration: float | None = None) -> Params:
    """Parameters of a named crane preset under a sea and a named control.

    `sea`: a named sea, a spec (`sine:...`, `jonswap:...`, `pm:...`; `sea.states.SPEC_HELP`)
    or a `sea.states` sea, at the preset's scale; a sea other than a regular one is
    tabulated over [0, `duration`] s (default `sea.states.SEA_TABLE_DURATION_S`)."""
    require_x64("preset")
    crane_v, bodies_v, gains, ops = _preset_values(name)
    crane = CraneGeometry(**_arrays(crane_v))
    bodies = Bodies(**_arrays(bodies_v))
    m2 = bodies_v["m2"]
    fs = PRETENSION_FRACTION * m2 * G
    dl = THRESHOLD_FRACTION * m2 * G
    taglines = dict(
        enabled=1.0, K=gains["K"], B=gains["B"], pretension=[fs] * 4, threshold=[dl] * 4,
        feedforward=0.0, winch_tau=0.0, winch_rate=0.0,  # (assumed) an ideal winch, docs/presets.md
    )
    hand_in, hand_out = hands(crane, bodies, ops["reach"])
    operators = dict(
        enabled=0.0, Ki=ops["Ki"], Ko=ops["Ko"], taut_in=ops["taut"], taut_out=ops["taut"],
        safe_force=safety()["safe_force_N"], hand_in=hand_in, hand_out=hand_out,
        attach_from_tip=0.0,  # (assumed) at the SBP's lower end, as in Fig. 2
    )
    p = as_params(
        crane=crane,
        bodies=bodies,
        taglines=Taglines(**_arrays(taglines)),
        operators=Operators(**_arrays(operators)),
        sea=sea_state(sea, name, duration),
        g=G,
        sharpness=0.01 * m2 * G,
        rigid_clamp=RIGID_CLAMP,
    )
    return with_control(p, control)


PRESETS = ("full-scale", "prototype")


def _arrays(values: dict) -> dict[str, Array]:
    """Each value as a float64 array, as `as_params` converts every leaf."""
    return {k: jnp.asarray(v, dtype=float) for k, v in values.items()}


def sea_state(sea, preset: str = "prototype", duration: float | None = None):
    """The ship motion of a sea: a named sea of the paper (calm, ss3, ss4,
    stewart-fig11, stewart-table2) or `ss3-irregular`, `ss4-irregular`, a spec or a
    `sea.states` sea, at the preset's scale (`sea.states.motion`)."""
    if isinstance(sea, str) and sea in SEAS:
        return sinusoids(**SEAS[sea])
    return motion(parse_sea(sea, preset), duration)


CONTROLS = {"none": (0.0, 0.0), "mtaps": (1.0, 0.0), "hmclm": (1.0, 1.0)}


def with_control(params: Params, control: str) -> Params:
    """Set the control: none (free double pendulum), mtaps (taglines) or hmclm
    (taglines and operators). Controls are data (flags), so a batch may mix them."""
    try:
        tl, op = CONTROLS[control]
    except KeyError:
        raise ParameterError(f"unknown control {control!r}; choose from {sorted(CONTROLS)}") from None
    params = eqx.tree_at(lambda p: p.taglines.enabled, params, jnp.asarray(tl))
    return eqx.tree_at(lambda p: p.operators.enabled, params, jnp.asarray(op))


def with_sea(params: Params, sea, preset: str = "prototype", duration: float | None = None) -> Params:
    """Replace the sea state: a ship-motion object, or a sea for `sea_state`."""
    motion = sea if callable(getattr(sea, "motion", None)) else sea_state(sea, preset, duration)
    return eqx.tree_at(lambda p: p.sea, params, motion)


def with_payload_mass(params: Params, m2) -> Params:
    """The lift of another payload: set the SBP's mass and scale with it what the paper
    sets from the payload's weight for each lift, the lines' pretension and threshold
    of Eq. 25 (so the presets' band stays 0.05 to 0.45 m2 g), and the smooth law's
    `sharpness` (0.01 m2 g in the presets).

    This is what a payload mass means everywhere at the command line
    (`simulate --set m2=...`, `batch-eval --m2`); a band given as well (`--set F_s=...`,
    `--set delta=...`) is applied after it and wins. `set_param(params, "m2", m2)` alone
    changes the mass and keeps the band (docs/presets.md).
    """
    ratio = jnp.asarray(m2) / params.bodies.m2
    p = set_param(params, "m2", m2)
    p = eqx.tree_at(lambda q: q.taglines.pretension, p, p.taglines.pretension * ratio[..., None])
    p = eqx.tree_at(lambda q: q.taglines.threshold, p, p.taglines.threshold * ratio[..., None])
    return eqx.tree_at(lambda q: q.sharpness, p, p.sharpness * ratio)


def control_name(params: Params) -> str:
    flags = (float(params.taglines.enabled), float(params.operators.enabled))
    for name, f in CONTROLS.items():
        if f == flags:
            return name
    return "custom"


def initial_sway_deg(theta1=0.0, psi1=0.0, theta2=0.0, psi2=0.0):
    """y0 from angles in degrees, rates zero."""
    return jnp.array([_D(theta1), _D(psi1), _D(theta2), _D(psi2), 0.0, 0.0, 0.0, 0.0])


PAPER_INITIAL_SWAY = dict(theta1=10.0, theta2=10.0)
"""The paper's 10 deg initial sway: theta1 = theta2 = 10 deg in-plane, the rest zero."""
