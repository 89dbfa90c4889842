"""RAOs of a box-shaped hull from a boundary-element solve (Capytaine, the `[hydro]`
extra): the roll, pitch and heave RAO table of a free-floating rigid box at zero
speed in deep water, in the conventions of docs/seas.md, as a `sea.rao.RaoTable`.

Capytaine is imported inside `box_rao` only; without it, a `ParameterError` names the
install (`pip install -e ".[hydro]"`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import time

import numpy as np

from .._errors import ParameterError
from .rao import CRANE_SHIP, DOFS, G, RaoTable

RHO = 1025.0  # kg/m^3, sea water
INSTALL = 'pip install -e ".[hydro]"'

GM_PER_BEAM = 0.0585
"""Default metacentric height as a fraction of the beam (the centre of gravity's
default height is the box's exact KM less GM_PER_BEAM x beam): with it the crane
ship's box (60 x 14 x 4.5 m, exact GM 0.82 m) rolls at 13.0 s in Capytaine's own
hydrostatics and inertia at the default panel size (docs/seas.md), the roll period
`sea.rao.CRANE_SHIP` assumes. A fraction of the beam keeps a Froude-scaled box's period
scaled too."""

DEFAULT_PANEL_M = 2.0
"""Default panel size, m: 3.3 s of solve for 31 frequencies and 25 headings of the
crane ship's box on one thread (docs/seas.md), its long- and short-wave limits within
the tests' tolerances (tests/test_hydro.py)."""

DEFAULT_ROLL_DAMPING = CRANE_SHIP.roll_damping
"""Added linear roll damping, fraction of critical (1): the closed-form crane ship's
10 % (bilge keels, viscous roll damping), which potential flow does not give (the
crane ship's box: 0.004 % of critical at its 13 s roll period)."""

BEAM_SEAS_DEG = 5.0
"""`BoxRao.roll_excitation` is given at a heading within this of beam seas (deg) only:
the closed form it is compared with drives roll by exp(-k T) alone in beam seas, and by
the wave's length average as well at other headings."""

LID_DEPTH = 0.01
"""The irregular-frequency lid's depth below the waterline, as a fraction of the
draught (a lid on the waterline itself is singular)."""


@dataclasses.dataclass(frozen=True)
class HydroBox:
    """A box hull for the BEM solve: `length`, `beam`, `draught` (m); `cog_height`,
    the centre of gravity's height above the keel (m; None: KM - GM_PER_BEAM beam);
    `roll_damping`, added linear roll damping as a fraction of critical (1); `panel`,
    the mesh's largest panel side (m)."""

    length: float
    beam: float
    draught: float
    cog_height: float | None = None
    roll_damping: float = DEFAULT_ROLL_DAMPING
    panel: float = DEFAULT_PANEL_M

    def check(self) -> None:
        """Raise `ParameterError` naming the first value out of range."""
        for name in ("length", "beam", "draught", "panel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be a positive number of m, got {v:g}")
        if not (math.isfinite(self.roll_damping) and 0 <= self.roll_damping < 1):
            raise ParameterError(f"roll_damping must be a fraction of critical in [0, 1), got {self.roll_damping:g}")
        if self.cog_height is not None:
            if not (math.isfinite(self.cog_height) and self.cog_height > 0):
                raise ParameterError(f"cog_height must be a positive number of m above the keel, got {self.cog_height:g}")
            if self.kg() >= self.km():
                raise ParameterError(f"cog_height {self.cog_height:g} m is at or above the box's metacentre "
                                     f"(KM = {self.km():.3f} m): the box would capsize; give a lower one")
        if self.panel > min(self.length, self.beam, self.draught):
            raise ParameterError(f"panel {self.panel:g} m is larger than the box's smallest side "
                                 f"({min(self.length, self.beam, self.draught):g} m); give a smaller one")

    def km(self) -> float:
        """The exact metacentre's height above the keel, m: T/2 + B^2 / (12 T)."""
        return 0.5 * self.draught + self.beam**2 / (12.0 * self.draught)

    def kg(self) -> float:
        """The centre of gravity's height above the keel, m."""
        return self.km() - GM_PER_BEAM * self.beam if self.cog_height is None else self.cog_height

    def resolution(self) -> tuple[int, int, int]:
        """Panels along x, y, z: each side at most `panel` m, x and y even (the mesh's
        two symmetry planes), at least 2 through the draught (with one, Capytaine's
        `generate_lid` of the symmetric mesh is empty)."""
        nx, ny, nz = (max(2, math.ceil(d / self.panel - 1e-9)) for d in (self.length, self.beam, self.draught))
        return nx + nx % 2, ny + ny % 2, nz


@dataclasses.dataclass(frozen=True)
class BoxRao:
    """`box_rao`'s result: `table` (roll, pitch rad/m, heave m/m, docs/seas.md's
    conventions); `roll_period`, the roll natural period implied by Capytaine's
    hydrostatics, inertia and added mass (s); `gm`, Capytaine's transverse metacentric
    height (m); `potential_roll_damping`, the radiation roll damping at the roll natural
    frequency as a fraction of critical (1); `roll_excitation` (nw,), the effective roll
    excitation at the table's frequencies as a fraction of the wave slope's
    hydrostatic moment (`effective_roll_excitation`), in beam seas: at
    `roll_excitation_heading`, the table's heading nearest +-90 deg, or None when none
    lies within BEAM_SEAS_DEG of it; `panels`, the hull's panels; `solve_s`, the wall
    time of mesh, hydrostatics and solve (s)."""

    table: RaoTable
    roll_period: float
    gm: float
    potential_roll_damping: float
    roll_excitation: np.ndarray | None
    roll_excitation_heading: float | None
    panels: int
    solve_s: float


def check_grid(omega, headings_deg) -> tuple[np.ndarray, np.ndarray]:
    """The frequencies (rad/s: positive, strictly increasing, at least 2) and headings
    (deg: in [-180, 180], strictly increasing, at least 1) as arrays, or a
    `ParameterError` naming the one out of range."""
    w = np.asarray(omega, dtype=float).ravel()
    h = np.asarray(headings_deg, dtype=float).ravel()
    if w.size < 2 or not np.all(np.isfinite(w)) or np.any(w <= 0) or np.any(np.diff(w) <= 0):
        raise ParameterError("omega: give at least 2 positive, strictly increasing frequencies (rad/s)")
    if h.size < 1 or not np.all(np.isfinite(h)) or np.any(np.abs(h) > 180) or np.any(np.diff(h) <= 0):
        raise ParameterError("headings: give distinct increasing headings in [-180, 180] deg")
    return w, h


def _capytaine():
    try:
        import capytaine.post_pro  # binds capytaine; post_pro has the RAO
    except ImportError:
        raise ParameterError(f"Capytaine is not installed; install the hydrodynamics extra with {INSTALL}") from None
    return capytaine


@contextlib.contextmanager
def _quiet_capytaine():
    """Capytaine's own log lines (per-problem notes) silenced for the solve."""
    log = logging.getLogger("capytaine")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def roll_inertia(M, A) -> np.ndarray:
    """Roll's effective inertia with sway free, kg m^2: M44 + A44 - (M24 + A24)^2 /
    (M22 + A22), of (6, 6) rigid-body inertia `M` and added mass `A` (nw, 6, 6) in the
    order surge, sway, heave, roll, pitch, yaw (about O1)."""
    T = M[None] + A
    return T[:, 3, 3] - T[:, 1, 3] * T[:, 3, 1] / T[:, 1, 1]


def effective_roll_excitation(omega, M, A, force, stiffness: float, heading_deg: float) -> np.ndarray:
    """The roll moment that drives roll with sway free, as a fraction of the wave
    slope's hydrostatic moment C44 k |sin mu| (1; the effective wave slope coefficient
    of ship-motion texts): |F4 - T42 / T22 F2| / (C44 k |sin mu|), T = M + A(w), with
    `force` (nw, 6) the excitation (Froude-Krylov and diffraction, surge to yaw, about
    O1) at `heading_deg` and `M`, `A`, `stiffness` as in `roll_inertia` and
    `natural_period`. The closed form's `sea.rao.BoxHull` takes it as exp(-k T); the
    sway-free roll equation (C44 - w^2 I(w) + i w B44) roll = F4 - T42 / T22 F2 makes
    the two rolls' ratio this coefficient's ratio to exp(-k T) when their inertia,
    stiffness and damping agree (docs/seas.md)."""
    T = M[None] + A
    effective = force[:, 3] - T[:, 3, 1] / T[:, 1, 1] * force[:, 1]
    k = np.asarray(omega) ** 2 / G
    return np.abs(effective) / (stiffness * k * abs(math.sin(math.radians(heading_deg))))


def natural_period(omega, inertia, stiffness: float) -> float:
    """The period (s) at which w^2 inertia(w) = stiffness, `inertia` (nw,) tabulated at
    `omega` (rad/s), by fixed-point iteration on the interpolated inertia (clamped at
    the grid's ends)."""
    w = math.sqrt(stiffness / float(np.mean(inertia)))
    for _ in range(50):
        w = math.sqrt(stiffness / float(np.interp(w, omega, inertia)))
    return 2.0 * math.pi / w


def box_rao(box: HydroBox, omega, headings_deg, *, progress: bool = False) -> BoxRao:
    """The roll, pitch and heave RAOs (rad/m, rad/m, m/m) of `box` at `omega` (rad/s)
    and `headings_deg` (deg, docs/seas.md), from Capytaine.

    Mesh: the wetted box (no deck), panels of at most `box.panel` m, its two symmetry
    planes used, and a lid at LID_DEPTH x draught below the waterline against
    irregular frequencies. Six rigid-body dofs about O1 (the waterplane's centre), the
    box floating free; mass = displacement (RHO), centre of gravity on the centreline
    amidships at `box.kg()`. Inertia and hydrostatic stiffness are Capytaine's
    (`compute_rigid_body_inertia`: the wetted volume homogeneously filled;
    `compute_hydrostatic_stiffness`: panel quadrature). Radiation and diffraction in
    deep water (`BEMSolver.fill_dataset`), RAO by `capytaine.post_pro.rao` with an
    added roll dissipation 2 zeta sqrt(C44 I(w)), I the roll's effective inertia with
    sway free (`roll_inertia`): zeta of critical at the roll resonance. Capytaine's
    complex amplitudes are written against e^{-i w t}: the table holds their
    conjugates (a phase lead on the wave, e^{+i w t}); its wave direction is the
    heading. Raises `ParameterError` for a bad box or grid, a wave shorter than the
    mesh resolves, or a missing Capytaine, before the solve."""
    box.check()
    w, h = check_grid(omega, headings_deg)
    cpt = _capytaine()
    import xarray as xr

    t0 = time.perf_counter()
    L, B, T = box.length, box.beam, box.draught
    mesh = cpt.mesh_parallelepiped(size=(L, B, T), center=(0.0, 0.0, -0.5 * T), resolution=box.resolution(),
                                   missing_sides={"top"}, reflection_symmetry=True)
    lid = mesh.generate_lid(z=-LID_DEPTH * T)
    if lid.nb_faces == 0:
        raise ParameterError(f"panel {box.panel:g} m: Capytaine made no irregular-frequency lid for this mesh; "
                             "give a smaller --panel")
    body = cpt.FloatingBody(mesh=mesh, lid_mesh=lid, dofs=cpt.rigid_body_dofs(rotation_center=(0.0, 0.0, 0.0)),
                            center_of_mass=(0.0, 0.0, box.kg() - T))
    shortest = 2.0 * math.pi * G / w[-1] ** 2
    if shortest < body.minimal_computable_wavelength:
        top = math.sqrt(2.0 * math.pi * G / body.minimal_computable_wavelength)
        raise ParameterError(f"omega: the shortest wave ({shortest:.1f} m at {w[-1]:g} rad/s) is shorter than "
                             f"{body.minimal_computable_wavelength:.1f} m, what panels of {box.panel:g} m resolve; "
                             f"keep omega at or below {top:.2f} rad/s or give a smaller --panel")
    with _quiet_capytaine():
        body.inertia_matrix = body.compute_rigid_body_inertia(rho=RHO)
        body.hydrostatic_stiffness = body.compute_hydrostatic_stiffness(rho=RHO, g=G)
        problems = xr.Dataset(coords={"omega": w, "wave_direction": np.radians(h),
                                      "radiating_dof": list(body.dofs), "water_depth": [np.inf],
                                      "rho": [RHO], "g": [G]})
        ds = cpt.BEMSolver().fill_dataset(problems, body, progress_bar=progress)
        dofs = list(body.dofs)
        order = ["Surge", "Sway", "Heave", "Roll", "Pitch", "Yaw"]
        M = body.inertia_matrix.sel(influenced_dof=order, radiating_dof=order).values
        A = ds["added_mass"].sel(omega=w).transpose("omega", "influenced_dof", "radiating_dof") \
            .sel(influenced_dof=order, radiating_dof=order).values.reshape(w.size, 6, 6)
        Bp = ds["radiation_damping"].sel(omega=w).transpose("omega", "influenced_dof", "radiating_dof") \
            .sel(influenced_dof=order, radiating_dof=order).values.reshape(w.size, 6, 6)
        C44 = float(body.hydrostatic_stiffness.sel(influenced_dof="Roll", radiating_dof="Roll"))
        inertia = roll_inertia(M, A)
        added = np.zeros((w.size, len(dofs), len(dofs)))
        r = dofs.index("Roll")
        added[:, r, r] = 2.0 * box.roll_damping * np.sqrt(C44 * inertia)
        dissipation = xr.DataArray(added, dims=("omega", "influenced_dof", "radiating_dof"),
                                   coords={"omega": w, "influenced_dof": dofs, "radiating_dof": dofs})
        X = cpt.post_pro.rao(ds, dissipation=dissipation)
        across = int(np.argmin(np.abs(np.abs(h) - 90.0)))  # the heading nearest beam seas
        roll_excitation, excitation_heading = None, None
        if abs(abs(h[across]) - 90.0) <= BEAM_SEAS_DEG:
            excitation_heading = float(h[across])
            F = ds["excitation_force"].sel(wave_direction=np.radians(h[across])).squeeze() \
                .transpose("omega", "influenced_dof").sel(influenced_dof=order).values.reshape(w.size, 6)
            roll_excitation = effective_roll_excitation(w, M, A, F, C44, excitation_heading)
    X = X.transpose(..., "omega", "wave_direction", "radiating_dof")  # singleton rho, g, depth first
    names = {"roll": "Roll", "pitch": "Pitch", "heave": "Heave"}
    values = np.stack([np.conj(X.sel(radiating_dof=names[d]).values.reshape(w.size, h.size)) for d in DOFS])
    Tn = natural_period(w, inertia, C44)
    wn = 2.0 * math.pi / Tn
    b_pot = float(np.interp(wn, w, Bp[:, 3, 3]))
    i_n = float(np.interp(wn, w, inertia))
    zeta_pot = b_pot / (2.0 * math.sqrt(C44 * i_n))
    table = RaoTable(w, h, values, source=f"capytaine box {L:g} x {B:g} x {T:g} m")
    return BoxRao(table, Tn, float(body.transversal_metacentric_height), zeta_pot, roll_excitation,
                  excitation_heading, mesh.nb_faces, time.perf_counter() - t0)
