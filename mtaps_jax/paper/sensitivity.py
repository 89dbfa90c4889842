"""How much each reproduced number moves with the values the paper does not give:
every variant's numbers against the baseline's (`sensitivity`)."""

from __future__ import annotations

from .scenarios import VARIANTS, _numbers_of, run_batch, variant_runs


def sensitivity(gains: dict, nominal: dict, continuous: dict, duration: float, *, static: bool,
                progress=None) -> list[dict]:
    """How each reproduced full-scale number moves when each `VARIANTS` value moves,
    at the calibrated `gains` (not recalibrated). `continuous`: the numbers of the
    continuous variants (solved with the main runs); each static variant (the joint,
    the winch) is solved here in a program of its own, or left out (and said so)
    without `static`."""
    results = dict(continuous)
    groups = {}  # one program per static signature (the clamp, the winch's state)
    for part in variant_runs(gains, True):
        p = part[2][0][0]
        groups.setdefault((p.rigid_clamp, p.winch_lag), []).append(part)
    for parts in groups.values():
        if not static:
            results.update({(v, value): None for v, value, _ in parts})
            continue
        runs = [r for _, _, rs in parts for r in rs]
        if progress is not None:
            names = sorted({v.label for v, _, _ in parts})
            print(f"reproduce: sensitivity to the {' and the '.join(names)} ({len(runs)} runs, a program of their "
                  "own)", file=progress, flush=True)
        results.update(_numbers_of(parts, *run_batch(runs, duration)))
    return [{"name": v.name, "label": v.label, "unit": v.unit, "nominal": v.nominal, "value": value, "why": v.why,
             "numbers": num, "delta": None if num is None else _delta(num, nominal)}
            for v in VARIANTS for (w, value), num in results.items() if w is v]


SENSITIVE = ("band_mtaps", "band_hmclm", "reduction_mtaps", "reduction_hmclm", "improvement", "settling_mtaps",
             "settling_hmclm")
"""The reproduced numbers the sensitivity table follows."""


def _delta(num: dict, nominal: dict) -> dict:
    out = {}
    for k in SENSITIVE:
        a, b = num[k], nominal[k]
        if isinstance(a, dict):
            out[k] = {sea: None if a[sea] is None or b[sea] is None else a[sea] - b[sea] for sea in a}
        else:
            out[k] = None if a is None or b is None else a - b
    return out
