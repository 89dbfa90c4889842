"""Derivatives at the size tuning and identification need them.

- **The tuner's workload**: the gradient of a scalar sway loss over a batch of 64
  full-scale scenarios (120 s; ss3 and ss4, MTAPS and HMCLM, 16 seeded draws each of
  the sea's phases and of L1, the cable damping and the payload mass within +-20 %)
  at K = 256,000 N/rad, B = 153,600 N s/rad, K_i = K_o = 0.5 s/rad, with respect to
  the log of K, B, K_i and K_o, by reverse mode (`jax.grad`, diffrax's checkpointed
  adjoint) and by forward mode (`mtaps_jax.model.grad.value_and_jacfwd`, `ForwardMode`),
  against the batch's forward solve; with peak memory (XLA's buffer assignment) and
  the gradient's error against central differences of the reference solve.
- **The identification Jacobian**: the three synthetic records of
  `benchmarks/identify.py`, its nine free parameters, the full records, the fit's
  solver and smooth law: the residual's forward-mode Jacobian against one residual
  evaluation, and its error against central differences of the reference solve.

The loss is the mean square of the four angles over the last third of each run (the
metrics' window), on the smooth law.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import mtaps_jax as m
from mtaps_jax.analysis.engine import batch_apply
from mtaps_jax.model.grad import value_and_jacfwd

from .work_precision import REFERENCE

GAINS = ("K", "B", "Ki", "Ko")
TUNER_GAINS = (256_000.0, 153_600.0, 0.5, 0.5)
TUNER_SEAS = ("ss3", "ss4")
TUNER_CONTROLS = ("mtaps", "hmclm")
DRAWS = 16
SPREAD = 0.2
"""+-20 % on L1, the cable damping and the payload mass."""
TUNER_DURATION, TUNER_RATE = 120.0, 10.0
FD_STEP = 1e-4
"""Central-difference step in the log of each parameter: truncation ~1e-8 relative,
the reference solve's error over the step ~1e-8."""
ACCURACY_REL = 1e-3
"""A gradient or Jacobian is accurate within this (relative, 2-norm) of the reference's
central differences."""


def tuner_batch(draws: int = DRAWS, seed: int = 0) -> m.Params:
    rng = np.random.default_rng(seed)
    runs = []
    for sea in TUNER_SEAS:
        for control in TUNER_CONTROLS:
            for _ in range(draws):
                p = dataclasses.replace(m.preset("full-scale", sea, control), smooth=True)
                for name, v in zip(GAINS, TUNER_GAINS):
                    p = m.set_param(p, name, v)
                p = eqx.tree_at(lambda q: q.sea.phase, p, jnp.asarray(rng.uniform(0, 2 * np.pi, p.sea.phase.shape)))
                for name in ("L1", "cable_damping"):
                    v = float(m.PARAMETERS[name].get(p)) * rng.uniform(1 - SPREAD, 1 + SPREAD)
                    p = m.set_param(p, name, v, edge_units=False)
                runs.append(m.with_payload_mass(p, float(p.bodies.m2) * rng.uniform(1 - SPREAD, 1 + SPREAD)))
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *runs)


def _with_gains(p, x):
    for i, name in enumerate(GAINS):
        p = m.set_param(p, name, jnp.exp(x[i]), edge_units=False)
    return p


def tuner_loss(batch, solver, engine="vmap"):
    ts = m.save_times(TUNER_DURATION, TUNER_RATE)
    window = ts >= ts[-1] * 2.0 / 3.0

    def loss(x):
        def one(p):
            q = m.simulate(_with_gains(p, x), ts, solver=solver).q
            return jnp.sum(jnp.where(window[:, None], q * q, 0.0)) / (4 * jnp.sum(window))

        return jnp.mean(batch_apply(one, batch, engine=engine))

    return loss


def peak_mib(compiled) -> float:
    """Peak memory of a compiled function from XLA's buffer assignment (temporaries,
    arguments, outputs), MiB."""
    ma = compiled.memory_analysis()
    return (ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes) / 2**20


def _compiled(fn, *args):
    t0 = time.perf_counter()
    c = jax.jit(fn).lower(*args).compile()
    return c, time.perf_counter() - t0


def _central(fn, x, step=FD_STEP):
    cols = []
    for i in range(x.size):
        e = jnp.zeros_like(x).at[i].set(step)
        cols.append((np.asarray(fn(x + e)) - np.asarray(fn(x - e))) / (2 * step))
    return np.stack(cols, axis=-1)


def _rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


def bench_tuner(median_time, quick: bool) -> dict:
    draws = 2 if quick else DRAWS
    batch = tuner_batch(draws)
    n = len(TUNER_SEAS) * len(TUNER_CONTROLS) * draws
    x0 = jnp.log(jnp.asarray(TUNER_GAINS))
    reps = 1 if quick else 3
    out = {"members": n, "duration_s": TUNER_DURATION, "gains": dict(zip(GAINS, TUNER_GAINS))}
    fwd, c = _compiled(tuner_loss(batch, m.SolverConfig()), x0)
    out["forward"] = {"ms": 1e3 * median_time(lambda: fwd(x0), reps, warmup=1), "compile_s": c, "peak_mib": peak_mib(fwd)}
    steps = jax.jit(jax.vmap(lambda p: m.simulate(_with_gains(p, x0), m.save_times(TUNER_DURATION, TUNER_RATE)).num_steps))(batch)
    out["steps"] = {"mean": float(jnp.mean(steps)), "max": int(jnp.max(steps))}
    ref_loss = jax.jit(tuner_loss(batch, REFERENCE))
    g_ref = _central(ref_loss, x0)
    out["reference_gradient"] = g_ref.tolist()
    methods = {
        "reverse (jax.grad, RecursiveCheckpointAdjoint)": jax.grad(tuner_loss(batch, m.SolverConfig())),
        "forward (value_and_jacfwd, ForwardMode)": lambda x: value_and_jacfwd(
            tuner_loss(batch, m.SolverConfig(adjoint="forward")), x)[1],
    }
    out["methods"] = {}
    for name, fn in methods.items():
        g, c = _compiled(fn, x0)
        t = median_time(lambda: g(x0), reps, warmup=1)
        out["methods"][name] = {"ms": 1e3 * t, "ratio_to_forward": 1e3 * t / out["forward"]["ms"], "compile_s": c,
                                "peak_mib": peak_mib(g), "error_rel": _rel(g(x0), g_ref)}
    best = min(out["methods"], key=lambda k: out["methods"][k]["ms"])
    out["fastest"] = best
    # The same forward solve and forward-mode gradient as independent solves (the batch
    # engine's "map", as the tuner runs on the CPU), side by side in this process.
    fwd, c = _compiled(tuner_loss(batch, m.SolverConfig(), engine="map"), x0)
    t_f = median_time(lambda: fwd(x0), reps, warmup=1)
    g, c_g = _compiled(lambda x: value_and_jacfwd(tuner_loss(batch, m.SolverConfig(adjoint="forward"), engine="map"),
                                                  x)[1], x0)
    t_g = median_time(lambda: g(x0), reps, warmup=1)
    r, c_r = _compiled(jax.grad(tuner_loss(batch, m.SolverConfig(), engine="map")), x0)
    t_r = median_time(lambda: r(x0), reps, warmup=1)
    out["map_engine"] = {"devices": len(jax.devices()), "forward_ms": 1e3 * t_f, "forward_compile_s": c,
                         "forward_mode_ms": 1e3 * t_g, "forward_mode_compile_s": c_g, "ratio_to_forward": t_g / t_f,
                         "peak_mib": peak_mib(g), "error_rel": _rel(g(x0), g_ref),
                         "reverse_ms": 1e3 * t_r, "reverse_compile_s": c_r, "reverse_ratio_to_forward": t_r / t_f,
                         "reverse_peak_mib": peak_mib(r), "reverse_error_rel": _rel(r(x0), g_ref)}
    return out


def bench_identify_jacobian(median_time, quick: bool) -> dict:
    """The identification residual's Jacobian against the residual, full records."""
    from mtaps_jax.identification.experiments import experiment
    from mtaps_jax.identification.problem import FIT_SOLVER, _build_residual, _parse_free

    from . import identify as bi

    duration = bi.QUICK_DURATION_S if quick else None
    exps = [experiment(str(p), duration=duration) for p in bi.RECORDS]
    truth = bi.truth(bi.RECORDS[0])
    free, targets = _parse_free(list(bi.FREE), exps, {k: v for k, v in truth.items() if k in bi.FREE})
    residual, args, _ = _build_residual(exps, free, targets)
    u0 = jnp.asarray([f.to_internal(f.start) for f in free])

    def res(u, solver):
        values = jnp.stack([f.from_internal(u[j]) for j, f in enumerate(free)])
        return residual(values, (args, jnp.asarray(np.inf), solver))

    reps = 1 if quick else 3
    fwd, c_f = _compiled(lambda u: res(u, FIT_SOLVER), u0)
    jac, c_j = _compiled(lambda u: value_and_jacfwd(lambda v: res(v, FIT_SOLVER), u), u0)
    t_f = median_time(lambda: fwd(u0), reps + 2)
    t_j = median_time(lambda: jac(u0), reps)
    ref = jax.jit(lambda u: res(u, dataclasses.replace(REFERENCE, adjoint="forward")))
    J_ref = _central(ref, u0)
    return {"records": [p.name for p in bi.RECORDS], "free": list(bi.FREE), "residuals": int(fwd(u0).size),
            "forward_ms": 1e3 * t_f, "jacobian_ms": 1e3 * t_j, "ratio": t_j / t_f,
            "target_ratio": 1 + 0.75 * len(free), "compile_s": {"residual": c_f, "jacobian": c_j},
            "error_rel": _rel(jac(u0)[1], J_ref)}


def markdown(tuner: dict | None, ident: dict | None) -> list[str]:
    lines = []
    if tuner:
        f = tuner["forward"]
        lines += ["", f"## The tuner's workload: gradient over a batch of {tuner['members']} full-scale scenarios", "",
                  f"{tuner['duration_s']:g} s each; ss3 and ss4, MTAPS and HMCLM, seeded phases and +-{SPREAD:.0%} on "
                  f"L1, the cable damping and the payload mass; K {TUNER_GAINS[0]:,.0f} N/rad, B {TUNER_GAINS[1]:,.0f} "
                  f"N s/rad, K_i = K_o = {TUNER_GAINS[2]:g} s/rad; smooth law; loss: mean q^2 over the last third; "
                  f"gradient with respect to log K, B, K_i, K_o. Solver steps per member: mean "
                  f"{tuner['steps']['mean']:.0f}, max {tuner['steps']['max']}. Errors against central differences "
                  f"(step {FD_STEP:g} in the log) of the reference solve.", "",
                  "| method | wall time (ms) | ratio to forward | peak memory (MiB) | error (relative) | trace + compile (s) |",
                  "|---|---|---|---|---|---|",
                  f"| forward solve of the batch | {f['ms']:.0f} | 1 | {f['peak_mib']:.1f} | | {f['compile_s']:.1f} |"]
        for name, v in tuner["methods"].items():
            lines.append(f"| {name} | {v['ms']:.0f} | {v['ratio_to_forward']:.2f} | {v['peak_mib']:.1f} | "
                         f"{v['error_rel']:.1e} | {v['compile_s']:.1f} |")
        e = tuner.get("map_engine")
        if e:
            lines += [f"| forward solve, independent solves (engine map, {e['devices']} device) | {e['forward_ms']:.0f} "
                      f"| 1 | | | {e['forward_compile_s']:.1f} |",
                      f"| forward mode, independent solves | {e['forward_mode_ms']:.0f} | {e['ratio_to_forward']:.2f} "
                      f"(to its own forward) | {e['peak_mib']:.1f} | {e['error_rel']:.1e} | "
                      f"{e['forward_mode_compile_s']:.1f} |",
                      f"| reverse, independent solves | {e['reverse_ms']:.0f} | {e['reverse_ratio_to_forward']:.2f} "
                      f"(to its own forward) | {e['reverse_peak_mib']:.1f} | {e['reverse_error_rel']:.1e} | "
                      f"{e['reverse_compile_s']:.1f} |"]
    if ident:
        lines += ["", "## The identification Jacobian", "",
                  f"Records {', '.join(ident['records'])}; free: {', '.join(ident['free'])}; the full records "
                  f"({ident['residuals']} weighted residuals), the fit's solver and smooth law. Target: at most "
                  f"{ident['target_ratio']:.2f} residual evaluations.", "",
                  "| quantity | value |", "|---|---|",
                  f"| residual (ms) | {ident['forward_ms']:.1f} |",
                  f"| Jacobian and residual, forward mode (ms) | {ident['jacobian_ms']:.1f} |",
                  f"| ratio | {ident['ratio']:.2f} |",
                  f"| error against the reference's central differences (relative) | {ident['error_rel']:.1e} |",
                  f"| trace + compile, residual / Jacobian (s) | {ident['compile_s']['residual']:.1f} / "
                  f"{ident['compile_s']['jacobian']:.1f} |"]
    return lines
