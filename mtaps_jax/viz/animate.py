"""An animation of the lift (`mtaps animate`, and the reproduction's `lift.gif`): the
ship's deck and boom, the anti-sway arms, the hoist cable, the four taglines coloured
by their tension within the band (Eq. 25), the operators' lines, the ASPD and the
SBP, in the earth frame (Eq. 11), one 3D panel per run, the panels in step.

A run is a `Scene`: its parameters and the sampled motion (from a `Trajectory`, or
from a `mtaps simulate --csv` record and its sidecar). The GIF is written with
matplotlib's Pillow writer."""

from __future__ import annotations

import dataclasses
import io
import math
import os
import tempfile
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from ..identification.experiments import _metadata_params
from ..model.kinematics import (
    crane_to_ship,
    hoist_outlet,
    rotation_matrix,
    ship_origin,
    ship_to_crane,
    tagline_outlets,
)
from ..model.params import Params
from ..sea.records import read_record

MAX_FRAMES = 300
"""Frames at most in one animation."""
MAX_GIF_BYTES = 5 * 2**20
"""Bytes at most of one GIF; `gif` lowers the resolution until it fits."""
DEFAULT_FRAMES = 150
DEFAULT_FPS = 10


@dataclasses.dataclass(frozen=True)
class Scene:
    """One run to draw: `params` (geometry, band, control), a `label`, and its samples:
    `t` (n,) s, `ship` (n, 3) roll rad, pitch rad, heave m, `aspd` and `tip` (n, 3) m in
    the crane frame, `tension` (n, 4) N (F, N, S, K), `operator` (n, 2) N."""

    params: Params
    label: str
    t: np.ndarray
    ship: np.ndarray
    aspd: np.ndarray
    tip: np.ndarray
    tension: np.ndarray
    operator: np.ndarray


def scene_of_trajectory(params: Params, traj, label: str) -> Scene:
    return Scene(params, label, *(np.asarray(getattr(traj, k)) for k in ("t", "ship", "aspd", "tip", "tension",
                                                                         "operator")))


def scene_of_record(path) -> Scene:
    """A `mtaps simulate --csv` output (and its sidecar) as a `Scene`; a file that is
    not one is an error naming what is missing."""
    rec = read_record(path)
    need = ["roll", "pitch", "heave", *[f"{b}_{a}" for b in ("aspd", "tip") for a in "xyz"],
            *[f"tension_{n}" for n in "FNSK"], "operator_in", "operator_out"]
    missing = [c for c in need if c not in rec.channels]
    if missing:
        raise ParameterError(f"{path}: not a `mtaps simulate --csv` trajectory (no column {missing[0]!r}); "
                             "animate draws what simulate writes")
    params, _ = _metadata_params(rec)
    col = lambda name: np.asarray(rec[name], dtype=float)  # noqa: E731  (SI: rad, m, N)
    xyz = lambda b: np.column_stack([col(f"{b}_{a}") for a in "xyz"])  # noqa: E731
    control = rec.metadata.get("control", "run")
    return Scene(params, f"{os.path.basename(str(path))} ({control})", np.asarray(rec.time, dtype=float),
                 np.column_stack([col("roll"), col("pitch"), col("heave")]), xyz("aspd"), xyz("tip"),
                 np.column_stack([col(f"tension_{n}") for n in "FNSK"]),
                 np.column_stack([col("operator_in"), col("operator_out")]))


def _to_earth(params: Params, ship, points):
    """Crane-frame `points` (n, k, 3) at the ship's motion `ship` (n, 3), in the earth
    frame (Eq. 11), m."""

    crane = params.crane

    def one(x, pts):
        R = rotation_matrix(x[0], x[1], jnp.zeros_like(x[0]))
        return ship_origin(crane, x)[None] + jax.vmap(lambda p: R @ crane_to_ship(crane, p))(pts)

    return np.asarray(jax.vmap(one)(jnp.asarray(ship), jnp.asarray(points)))


def _crane_points(params: Params):
    """The boom's fixed points in the crane frame (m): O2, the boom's end, the arms'
    roots and outlets, D, and the deck's corners."""

    c = params.crane
    luff = float(c.luff)
    along = np.array([math.cos(luff), 0.0, math.sin(luff)])
    L = max(float(c.L_OD), float(c.L_OE), float(c.L_OH))
    outlets = np.asarray(tagline_outlets(c))
    H = float(c.L_OH) * along
    E = float(c.L_OE) * along
    M = H + np.array([0.0, -float(c.L_HM), 0.0])
    M2 = H + np.array([0.0, float(c.L_HM), 0.0])
    D = np.asarray(hoist_outlet(c))
    hands = np.stack([np.asarray(params.operators.hand_in), np.asarray(params.operators.hand_out)])
    hands_c = np.stack([np.asarray(ship_to_crane(c, jnp.asarray(h))) for h in hands])
    rest_tip_z = float(D[2] - params.bodies.L1 - params.bodies.L2 - 0.5 * params.bodies.sbp_length)
    deck_z = min(0.0, float(hands_c[:, 2].min()), rest_tip_z) - 0.05 * L
    span = 0.75 * L
    deck = np.array([[-0.3 * L, -span, deck_z], [1.2 * L, -span, deck_z], [1.2 * L, span, deck_z],
                     [-0.3 * L, span, deck_z], [-0.3 * L, -span, deck_z]])
    fixed = np.vstack([np.zeros(3), L * along, E, outlets[0], H, M, outlets[1], M2, outlets[2], outlets[3], D,
                       hands_c, deck])
    return fixed


def _frames(scenes, frames: int, until: float | None = None):
    """The common times of the panels: `frames` uniform samples over the shortest run
    (up to `until` s)."""
    end = min(float(s.t[-1]) for s in scenes)
    start = max(float(s.t[0]) for s in scenes)
    if until is not None:
        if not (until > 0 and math.isfinite(until)):
            raise ParameterError(f"until must be a positive number of s, got {until!r}")
        if not start < until <= end:
            raise ParameterError(f"until = {until:g} s lies outside the runs' common span ({start:g} to {end:g} s); "
                                 f"give a time within it, or leave it out to draw to {end:g} s")
        end = float(until)
    return np.linspace(start, end, frames)


def _resample(scene: Scene, times):
    at = lambda a: np.stack([np.interp(times, scene.t, a[:, j]) for j in range(a.shape[1])], axis=1)  # noqa: E731
    return at(scene.ship), at(scene.aspd), at(scene.tip), at(scene.tension), at(scene.operator)


def figure_frames(scenes, frames: int = DEFAULT_FRAMES, dpi: int = 72, until: float | None = None):
    """(figure, update, n): a matplotlib figure with one 3D panel per scene and
    `update(i)` drawing frame i of n, uniform over the runs' common time (up to
    `until` s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors

    if not 1 <= len(scenes) <= 3:
        raise ParameterError(f"animate draws 1 to 3 runs side by side, got {len(scenes)}")
    if not (isinstance(frames, int) and 2 <= frames <= MAX_FRAMES):
        raise ParameterError(f"frames must be a whole number from 2 to {MAX_FRAMES}, got {frames!r}")
    times = _frames(scenes, frames, until)
    fig = plt.figure(figsize=(4.2 * len(scenes) + 0.9, 4.4), dpi=dpi)
    cmap = matplotlib.colormaps["plasma"]
    panels = []
    for k, sc in enumerate(scenes):
        ship, aspd, tip, tension, operator = _resample(sc, times)
        fixed = _crane_points(sc.params)
        n_fixed = fixed.shape[0]
        pts = np.concatenate([np.repeat(fixed[None], frames, 0), aspd[:, None], tip[:, None]], axis=1)
        earth = _to_earth(sc.params, ship, pts)
        lo, hi = (np.asarray(b, dtype=float) for b in sc.params.taglines.band)
        ax = fig.add_subplot(1, len(scenes), k + 1, projection="3d")
        allp = earth.reshape(-1, 3)
        mid, half = (allp.max(0) + allp.min(0)) / 2, (allp.max(0) - allp.min(0)).max() / 2
        for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid):
            setter(m - half, m + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=18, azim=-58)
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_title(sc.label, fontsize=9)
        lines = {name: ax.plot([], [], [], **cast(dict[str, Any], style))[0] for name, style in (
            ("deck", dict(color="0.55", lw=1.0)), ("boom", dict(color="0.2", lw=2.5)),
            ("arms", dict(color="0.35", lw=1.5)), ("cable", dict(color="k", lw=1.0)),
            ("sbp", dict(color="tab:brown", lw=4.0)), ("op_in", dict(color="tab:green", lw=1.0)),
            ("op_out", dict(color="tab:green", lw=1.0, ls="--")))}
        tags = [ax.plot([], [], [], lw=1.3)[0] for _ in range(4)]
        (aspd_dot,) = ax.plot([], [], [], "s", color="tab:blue", ms=4)
        if k == 0:
            ax.legend([lines["cable"], aspd_dot, lines["sbp"], tags[0], lines["op_in"]],
                      ["hoist cable", "ASPD", "SBP", "taglines", "operators' lines"], fontsize=6, loc="upper left")
        panels.append(dict(earth=earth, n_fixed=n_fixed, tension=tension, operator=operator, lo=lo, hi=hi,
                           lines=lines, tags=tags, aspd=aspd_dot, params=sc.params))
    norm = colors.Normalize(0.0, 1.0)
    fig.subplots_adjust(left=0.0, right=0.9, bottom=0.04, top=0.93, wspace=0.0)
    bar = fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), cax=fig.add_axes((0.92, 0.2, 0.012, 0.6)))
    bar.set_label("tagline tension in its band (0: F_s - delta, 1: F_s + delta)", fontsize=7)
    bar.ax.tick_params(labelsize=6)
    stamp = fig.text(0.01, 0.02, "", fontsize=8)

    def seg(line, a, b):
        line.set_data_3d([a[0], b[0]], [a[1], b[1]], [a[2], b[2]])

    def poly(line, pts):
        line.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])

    def update(i):
        for pn in panels:
            e = pn["earth"][i]
            # fixed: 0 O2, 1 boom end, 2 E, 3 F, 4 H, 5 M, 6 N, 7 M', 8 S, 9 K, 10 D, 11-12 hands, 13-17 deck
            O2, end, E, F, H, M, N, M2, S, K, D = (e[j] for j in range(11))
            hands = e[11:13]
            p1, tip = e[pn["n_fixed"]], e[pn["n_fixed"] + 1]
            poly(pn["lines"]["deck"], e[13:18])
            seg(pn["lines"]["boom"], O2, end)
            poly(pn["lines"]["arms"], np.stack([E, F, np.full(3, np.nan), H, M, N, np.full(3, np.nan), H, M2, S]))
            seg(pn["lines"]["cable"], D, p1)
            seg(pn["lines"]["sbp"], p1, tip)
            pn["aspd"].set_data_3d([p1[0]], [p1[1]], [p1[2]])
            enabled = float(np.asarray(pn["params"].taglines.enabled)) > 0
            for j, (line, outlet) in enumerate(zip(pn["tags"], (F, N, S, K))):
                if enabled:
                    seg(line, outlet, p1)
                    share = (pn["tension"][i, j] - pn["lo"][j]) / max(pn["hi"][j] - pn["lo"][j], 1e-12)
                    line.set_color(cmap(float(np.clip(share, 0.0, 1.0))))
                else:
                    line.set_data_3d([], [], [])
            operators = float(np.asarray(pn["params"].operators.enabled)) > 0
            for name, hand in zip(("op_in", "op_out"), hands):
                if operators:
                    seg(pn["lines"][name], hand, tip)
                else:
                    pn["lines"][name].set_data_3d([], [], [])
        stamp.set_text(f"t = {times[i]:.1f} s")
        return []

    return fig, update, frames


def gif(scenes, frames: int = DEFAULT_FRAMES, fps: int = DEFAULT_FPS, until: float | None = None) -> bytes:
    """The animation of `scenes` as GIF bytes, `frames` frames at `fps` over the runs'
    common time (up to `until` s); the resolution is lowered until it fits
    `MAX_GIF_BYTES`."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    if not (isinstance(fps, int) and 1 <= fps <= 50):
        raise ParameterError(f"fps must be a whole number from 1 to 50, got {fps!r}")
    for dpi in (72, 56, 44, 34):
        fig, update, n = figure_frames(scenes, frames, dpi=dpi, until=until)
        anim = FuncAnimation(fig, update, frames=n, blit=False)
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "lift.gif")
            anim.save(path, writer=PillowWriter(fps=fps))
            data = open(path, "rb").read()
        plt.close(fig)
        if len(data) <= MAX_GIF_BYTES:
            return data
    raise ParameterError(f"the animation takes {len(data) / 2**20:.1f} MB even at {dpi} dpi; give fewer --frames")


def gif_frames(data: bytes) -> int:
    """The number of frames of GIF bytes (Pillow)."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return int(getattr(im, "n_frames", 1))
