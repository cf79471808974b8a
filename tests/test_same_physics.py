"""The twins' measures stay those of the code before the speed work (issue 18).

Each batch below was run on the CPU (float32, one core) at commit 854f8e6, before the
drum's images, the flow's surface heights and the heap's lift checks moved to the device
or were vectorised, and before finished worlds were retired; the values are that run's.
A batch is rerun exactly as it was (the same sets, seeds and batch: a world's result
depends on its batch only through round-off, which the contacts amplify), and each
measure must stay within the seed-to-seed spread of its preset (tiny): 2.0 deg for the
drum's dynamic angle (2.0-2.5 deg between 4 seeds, twins/drum.py), 2.0 deg for the heap's
angle, 5 % for the flow rates and Beverloo's C. On this kind of machine they agree to
round-off (the refactored measurements are the same arithmetic).
"""

import numpy as np
import pytest

from twins import drum, flow, heap

HEAP_SETS = [  # (restitution, mu_s, mu_r, ced) -> angle of repose [deg] at 854f8e6
    ((0.5, 0.2, 0.4, 1e4), 37.186),
    ((0.5, 0.8, 0.05, 4e4), 40.504),
    ((0.9, 0.15, 0.7, 0.0), 23.998),
    ((0.9, 0.5, 0.1, 3e4), 41.072),
    ((0.9, 1.0, 0.7, 7e4), 56.372),
]
DRUM_SETS = [  # dynamic angle [deg] at 10, 30, 50 rpm at 854f8e6
    ((0.5, 0.5, 0.1, 0.0), (39.345, 47.564, 53.682)),
    ((0.5, 0.3, 0.3, 2e4), (50.964, 54.219, 57.066)),
]
FLOW_SETS = [  # Beverloo C [kg/m^3], rates [g/s] at the tiny orifices at 854f8e6
    ((0.5, 0.5, 0.1, 1e4), 192.594, (0.0, 19.395, 30.439, 42.913)),
    ((0.9, 0.2, 0.3, 0.0), 319.145, (0.0, 19.509, 33.541, 49.891)),
]
NAMES = ("restitution", "mu_s", "mu_r", "ced")


def _sets(rows):
    return [dict(zip(NAMES, row[0])) for row in rows]


def test_heap_angles_as_before():
    recs = heap.run_heap_batch(_sets(HEAP_SETS), preset="tiny", seeds=0, device="cpu")
    for rec, (_, angle) in zip(recs, HEAP_SETS):
        assert rec["status"] == "ok"
        assert rec["angle_of_repose_deg"] == pytest.approx(angle, abs=2.0)


def test_drum_angles_as_before():
    recs = drum.run_drum_batch(_sets(DRUM_SETS), preset="tiny", seeds=[0, 1], device="cpu")
    for rec, (_, angles) in zip(recs, DRUM_SETS):
        got = [r["dynamic_angle_deg"] for r in rec["results"]]
        np.testing.assert_allclose(got, angles, atol=2.0)


def test_flow_rates_as_before():
    recs = flow.run_flow_batch(_sets(FLOW_SETS), preset="tiny", seeds=0, device="cpu")
    for rec, (_, c, rates) in zip(recs, FLOW_SETS):
        assert rec["beverloo_C"] == pytest.approx(c, rel=0.05)
        np.testing.assert_allclose(rec["mass_flow_g_s"], rates, rtol=0.05, atol=0.5)
