"""A fast stand-in twin for the study machinery's tests: records from a known function
of the parameters, a log of every sample computed, and failures on request."""

import math
import os

import numpy as np

from twins.common import Condition, Twin, parse_parameters

LOG = os.environ.get("FAKE_TWIN_LOG")
FAIL_MU_S = -1.0  # a sample with this mu_s raises (as a NaN in the engine would)
INTERRUPT_AFTER = None  # raise KeyboardInterrupt after this many batches
_batches = [0]


def run_fake_batch(parameter_sets, *, conditions=None, preset="tiny", seeds=0, device=None,
                   progress=None):
    rpm = (conditions or {}).get("rpm")
    parameter_sets = [parse_parameters(p) for p in parameter_sets]   # as a real twin does
    _batches[0] += 1
    if INTERRUPT_AFTER is not None and _batches[0] > INTERRUPT_AFTER:
        raise KeyboardInterrupt("killed")
    if any(p["mu_s"] == FAIL_MU_S for p in parameter_sets):
        raise RuntimeError("world 0, step 12, particle 3: velocity is not finite")
    out = []
    rpms = list(rpm or [10.0])
    for p, s in zip(parameter_sets, seeds):
        if LOG:
            with open(LOG, "a") as fh:
                fh.write(f"{p['restitution']!r} {p['mu_s']!r} {p['mu_r']!r} {p['ced']!r} {s}\n")
        # a replicate "noise" of +-0.01 deg by the seed's parity: it averages out over the
        # seeds of a design point (replicated centre points take seeds 0, 1, 2, 3, ...)
        angle = (20 + 30 * p["mu_r"] + 1e-4 * p["ced"] + 2 * math.sin(p["mu_s"])
                 + 0.01 * (-1) ** s)
        out.append({"status": "ok", "device": "cpu", "n_particles": 10,
                    "units": {"angle_deg": "deg", "angle_by_rpm_deg": "deg"},
                    "angle_deg": angle,
                    "angle_by_rpm_deg": [angle + 0.1 * r for r in rpms]})
    return out


def flatten(rec: dict) -> dict:
    """Every key that the record gives units for: scalars, and lists along ``rpm``."""
    out = {}
    for key, unit in rec.get("units", {}).items():
        if key not in rec:
            continue
        val = rec[key]
        if isinstance(val, (int, float)) or val is None:
            out[key] = (val, unit, None)
        elif isinstance(val, (list, tuple, np.ndarray)):
            out[key] = (list(val), unit, "rpm")
    return out


TWIN = Twin(name="drum", instrument="fake drum", presets={"tiny": None, "paper": None},
            measures={"angle_deg": "deg"},
            condition=Condition("rpm", "rpm", "drum speed"), run_batch=run_fake_batch,
            flatten=flatten, values=lambda rec, name: list(np.atleast_1d(rec[name])), cli=None)
