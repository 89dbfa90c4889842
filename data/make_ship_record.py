"""Regenerate the packaged ship-motion record mtaps_jax/resources/ships/ (exactly: seeded).

    python data/make_ship_record.py [--force]

The record is the full-scale ship's roll, pitch and heave in the `ss3-irregular` sea
(JONSWAP, Hs 1.25 m, Tp 12.8 s, waves at 125 deg, through the package's closed-form box
hull RAOs; docs/seas.md) as the sea module computes it (`sea.states.evaluate`, 256
seeded harmonics, realisation `SEED`), sampled at `RATE_HZ` for `DURATION_S`: a
motion-only record (docs/data.md) for `mtaps simulate --sea-record ship-ss3-irregular`,
which any installed copy of the package finds by that name. Its sidecar states the sea,
the preset, the sampling rate and that the record is synthetic.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from mtaps_jax.analysis.files import atomic_write  # noqa: E402
from mtaps_jax.sea.states import evaluate, parse_sea  # noqa: E402

NAME = "ship-ss3-irregular"
PRESET = "full-scale"
SEED = 1
SEA = f"ss3-irregular;seed={SEED}"
RATE_HZ = 10.0
"""Samples a second: 128 a peak period (`Record.ship_motion` smooths a record sampled
faster than its 0.1 s knots, and interpolates this one's samples)."""
DURATION_S = 600.0
"""Ten minutes: the examples' runs (300 s) and more, in about 180 kB."""
OUT = HERE.parent / "mtaps_jax" / "resources" / "ships"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="overwrite the existing record")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    sea = parse_sea(SEA, PRESET)
    t = np.arange(0.0, DURATION_S + 0.5 / RATE_HZ, 1.0 / RATE_HZ)
    x = evaluate(sea, t)[0]
    rows = ["time [s],roll [deg],pitch [deg],heave [m]"]
    rows += [f"{ti:.1f},{np.degrees(r):.5f},{np.degrees(p):.5f},{h:.5f}" for ti, r, p, h in zip(t, *x)]
    meta = {
        "preset": PRESET,
        "synthetic": True,
        "sampling_rate_Hz": RATE_HZ,
        "sea": SEA,
        "description": f"ship motion only (no swing angle): the {PRESET} ship in {sea.label}, "
                       "computed by the sea module (python data/make_ship_record.py)",
        "significant_amplitude": {  # 2 x RMS of the series (docs/seas.md)
            "roll_deg": float(2 * np.std(np.degrees(x[0]))),
            "pitch_deg": float(2 * np.std(np.degrees(x[1]))),
            "heave_m": float(2 * np.std(x[2])),
        },
    }
    csv = OUT / f"{NAME}.csv"
    atomic_write(csv, "\n".join(rows) + "\n", force=args.force)
    atomic_write(csv.with_name(csv.name + ".json"), json.dumps(meta, indent=2) + "\n", force=args.force)
    print(f"wrote {csv} ({csv.stat().st_size / 1e3:.0f} kB) and its sidecar")
    return 0


if __name__ == "__main__":
    sys.exit(main())
