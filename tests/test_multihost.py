"""Beyond one process: two processes on this machine (a localhost coordinator, CPU
collectives over gloo) evaluate one batch together under `jax.distributed`, as the
README's multi-host lines say, and each gets the whole result, equal to one
process's."""

import json
import socket
import subprocess
import sys
import textwrap

import numpy as np

import mtaps_jax as m
from mtaps_jax.analysis import batch as _batch

MULTIHOST_RTOL = 1e-12
"""Relative to max(1, |value|): each run is the same independent solve wherever it
runs (`engine="map"`), so the processes' results equal one process's to rounding."""
TIMEOUT_S = 600

_WORKER = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    process_id, processes, address = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    jax.distributed.initialize(coordinator_address=address, num_processes=processes, process_id=process_id)
    import numpy as np
    import mtaps_jax as m
    from mtaps_jax.analysis import batch as _batch
    assert jax.process_count() == processes and len(jax.devices()) == processes * len(jax.local_devices())
    p = m.preset("prototype", "stewart-table2", "mtaps")
    batch, rows = _batch.grid(p, seas=("stewart-table2",), controls=("mtaps", "hmclm"), K=(1000.0, 2000.0, 3000.0))
    out = _batch.evaluate_batch(batch, m.save_times(4.0, 10.0), engine="map")
    print(json.dumps({"devices": len(jax.devices()), "runs": len(rows),
                      "metrics": {k: np.asarray(v, float).tolist() for k, v in out.items()}}))
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _gap(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return float("inf")
    f = np.isfinite(a)
    return float(np.max(np.abs(a[f] - b[f]) / np.maximum(1.0, np.abs(b[f])), initial=0.0))


def test_two_processes_evaluate_one_batch_together(prototype):
    address = f"localhost:{_free_port()}"
    workers = [subprocess.Popen([sys.executable, "-c", _WORKER, str(i), "2", address], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = []
    for w in workers:
        try:
            stdout, stderr = w.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            for other in workers:
                other.kill()
            raise
        assert w.returncode == 0, stderr[-3000:]
        outs.append(json.loads(stdout.strip().splitlines()[-1]))
    batch, rows = _batch.grid(prototype, seas=("stewart-table2",), controls=("mtaps", "hmclm"), K=(1000.0, 2000.0, 3000.0))
    single = _batch.evaluate_batch(batch, m.save_times(4.0, 10.0), engine="map")
    for out in outs:  # every process holds the whole result
        assert out["devices"] == 2 and out["runs"] == len(rows) == 7
        assert set(out["metrics"]) == set(single)
        worst = max(_gap(out["metrics"][k], single[k]) for k in single)
        assert worst <= MULTIHOST_RTOL, worst
