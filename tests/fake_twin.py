"""A fast stand-in twin for the study machinery's tests: records from a known function
of the parameters, a log of every sample computed, and failures on request."""

import math
import os

LOG = os.environ.get("FAKE_TWIN_LOG")
FAIL_MU_S = -1.0  # a sample with this mu_s raises (as a NaN in the engine would)
INTERRUPT_AFTER = None  # raise KeyboardInterrupt after this many batches
_batches = [0]


def run_fake_batch(parameter_sets, preset, seeds, *, device=None, rpm=None):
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
        angle = 20 + 30 * p["mu_r"] + 1e-4 * p["ced"] + 2 * math.sin(p["mu_s"]) + 0.01 * s
        out.append({"status": "ok", "device": "cpu", "n_particles": 10,
                    "units": {"angle_deg": "deg", "angle_by_rpm_deg": "deg"},
                    "angle_deg": angle,
                    "angle_by_rpm_deg": [angle + 0.1 * r for r in rpms]})
    return out
