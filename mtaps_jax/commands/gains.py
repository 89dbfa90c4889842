"""`mtaps gains`: the gains a sea-state schedule gives for a sea (`tuning.schedule`),
with the verified figures of the cells around it."""

from __future__ import annotations

import math

from .._errors import ParameterError
from ..model.presets import PRESETS
from ..tuning.schedule import KINDS, Schedule, sea_of
from ._common import add_quiet, add_strict, dumps, read_table, real, warn

SCHEDULES = {"full-scale": "sea-schedule-full-scale"}
"""The packaged sea-state schedule of each preset (mtaps_jax/resources/tuning/)."""
UNITS = {"K": "N/rad", "B": "N s/rad", "Ki": "s/rad", "Ko": "s/rad"}
MASS_RTOL = 1e-6
"""A payload mass within this share of the schedule's is the schedule's."""


def load(text: str | None, preset_name: str, option: str = "--schedule", doc: dict | None = None) -> Schedule:
    """The schedule `text` names (a tune's PREFIX.json or a packaged name), by default
    the preset's packaged one, read from `doc` where the caller has read it already;
    one of another preset is an error."""
    if text is None:
        if preset_name not in SCHEDULES:
            raise ParameterError(f"--preset {preset_name}: no packaged sea-state schedule (there is one for "
                                 f"{', '.join(SCHEDULES)}); tune one with tune --config FILE.toml holding a "
                                 f"[schedule] grid (docs/tuning.md) and give it with {option} PREFIX.json")
        text = SCHEDULES[preset_name]
    schedule = Schedule.from_table(read_table(text, option, SCHEDULES["full-scale"]) if doc is None else doc, text)
    if schedule.preset != preset_name:
        raise ParameterError(f"{option} {text}: the schedule is of the {schedule.preset} preset, not {preset_name}; "
                             f"give --preset {schedule.preset} or a schedule of {preset_name}")
    return schedule


def check_mass(schedule: Schedule, m2: float | None, given: str = "--m2 {m2:g}", option: str = "--schedule") -> None:
    """A payload mass other than the schedule's is an error naming how it was `given` and
    the `option` that takes another schedule."""
    if m2 is not None and abs(m2 - schedule.m2) > MASS_RTOL * schedule.m2:
        raise ParameterError(f"{given.format(m2=m2)}: the schedule {schedule.source} is tuned for m2 "
                             f"{schedule.m2:g} kg; the band and the gains scale with the payload, so tune a schedule "
                             f"for that mass (tune --config {SCHEDULES['full-scale']} --m2 {m2:g} --out PREFIX) and "
                             f"give it with {option} PREFIX.json")


def run(args) -> int:
    name = args.preset or "full-scale"
    if name not in PRESETS:
        raise ParameterError(f"--preset {name}: unknown; choose from {', '.join(sorted(PRESETS))}")
    control = args.control or "hmclm"
    if control not in KINDS:
        raise ParameterError(f"--control {control}: a schedule gives gains for {', '.join(KINDS)}")
    if args.m2 is not None and not (math.isfinite(args.m2) and args.m2 > 0):
        raise ParameterError(f"--m2 {args.m2:g} must be a positive mass in kg")
    hs, tp, heading, gamma = sea_of(args.sea, name)
    schedule = load(args.schedule, name)
    check_mass(schedule, args.m2)
    gains, corners, warnings = schedule.at(control, hs, tp, heading)
    if abs(gamma - schedule.grid.gamma) > 1e-9:
        warnings.append(f"the sea's gamma {gamma:g} is not the schedule's {schedule.grid.gamma:g}: its gains are "
                        "interpolated by Hs, Tp and heading alone")
    if "rao=" in args.sea.replace(" ", ""):
        warnings.append("the sea names its own RAO table (rao=): the schedule was tuned through the preset's hull, "
                        "and its gains take no account of another")
    doc = {
        "preset": name, "sea": args.sea, "hs_m": hs, "tp_s": tp, "heading_deg": heading, "control": control,
        "m2": schedule.m2, "schedule": schedule.source, "gains": gains,
        "winch_tau_s": schedule.winch[0], "winch_rate_N_per_s": schedule.winch[1],
        "cells": [{"sea": schedule.grid.spec(*c.node), "weight": c.weight, "gains": c.gains, **c.figures}
                  for c in corners],
        "warnings": warnings,
    }
    if args.json:
        print(dumps(doc))
    else:
        print(f"{control} gains for {args.sea} (Hs {hs:g} m, Tp {tp:g} s, heading {heading:g} deg), m2 "
              f"{schedule.m2:g} kg, from {schedule.source}:")
        print("  " + ", ".join(f"{g} {v:.4g} {UNITS[g]}" for g, v in gains.items()))
        print("  the cells around it (weight; verified: worst reduction %, line headroom N, probabilities over "
              "the exposure):")
        for c in corners:
            f = c.figures
            probs = ", ".join(f"{k.removeprefix('p_')} {f[k]:.2g}" for k in ("p_band", "p_operator", "p_slack")
                              if isinstance(f.get(k), (int, float)))
            print(f"  {schedule.grid.spec(*c.node)}: {c.weight:.3f}; {_fmt(f.get('worst_reduction_mean_pct'))} %, "
                  f"{_fmt(f.get('worst_headroom_N'))} N; {probs}")
        print(f"  give them to a run: mtaps simulate --preset {name} --sea '{args.sea}' --control {control} "
              + " ".join(f"--{g} {v:.6g}" for g, v in gains.items())
              + f" --set winch_tau={schedule.winch[0]:g} --set winch_rate={schedule.winch[1]:g}")
    return warn(args, warnings)


def _fmt(v) -> str:
    return "-" if not isinstance(v, (int, float)) else f"{v:.1f}"


def add_parser(sub):
    gp = sub.add_parser("gains", help="the gains a sea-state schedule gives for a sea, and the verified cells around it")
    gp.add_argument("--preset", help="full-scale or prototype (default full-scale)")
    gp.add_argument("--sea", required=True, help="an irregular sea, jonswap:Hs=M;Tp=S;heading=DEG (or an irregular "
                    "preset whose Hs, Tp and heading lie in the schedule's grid), at the preset's scale (required: "
                    "no default)")
    gp.add_argument("--control", help="mtaps (K, B) or hmclm (K, B, Ki, Ko) (default hmclm)")
    gp.add_argument("--m2", type=real, help="the payload mass, kg: the schedule's, or refused (default: the "
                    "schedule's)")
    gp.add_argument("--schedule", metavar="NAME|FILE.json",
                    help="a sea-state schedule (a tune's PREFIX.json with a [schedule] grid) or a packaged one's "
                    "name (default: the preset's, " + ", ".join(SCHEDULES.values()) + ")")
    gp.add_argument("--json", action="store_true", help="print the gains and the cells as JSON (default: text)")
    add_strict(gp)
    add_quiet(gp)
    gp.set_defaults(func=run)
    return gp
