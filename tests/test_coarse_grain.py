"""Coarse graining (demwarp.materials.coarse_grained, presets NAME:cgK): the scaling rules,
the air-drag rule against Stokes' law, and the GranuHeap twin at ``tiny`` against its
particles 1.5 times larger, with and without the rules.

The heap comparison is on each parameter's effect (the angle with it minus the angle of the
base model at the same particles): what no parameter rule can keep, the number of particles
across the 40 mm base, makes the coarse heap steeper by itself (about 5 deg here), and the
rules are about the parameters.
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from demwarp.materials import PARAMETERS, BodyForces, ContactLaw, Material, coarse_grained
from demwarp.model import ModelBuilder
from demwarp.simulation import Simulation
from studies.discrepancy import finer_preset
from twins import common, heap

# one worker runs the module, so its module fixture (the expensive batch) runs once
pytestmark = pytest.mark.xdist_group("coarse_grain")

K = 1.5
SEEDS = [0, 1, 2]
BASE = {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.05, "ced": 0.0}
GAMMA = 0.1     # J/m^2: raises the fine heap by about 10 deg
CED = 2.0e4     # J/m^3: by about 5 deg


def test_rules():
    fine = {"restitution": 0.4, "mu_s": 0.6, "mu_r": 0.2, "ced": 3.0e4, "wall_ced": 1e4,
            "rolling_damping": 0.3, "cohesion_range": 0.1, "restitution_slope": 2.0,
            "surface_energy": 0.02, "wall_surface_energy": 0.01, "air_drag": 10.0}
    out = coarse_grained(fine, 2.0)
    moved = {n: out[n] / fine[n] for n in fine if out[n] != fine[n]}
    assert moved == {"surface_energy": 2.0, "wall_surface_energy": 2.0, "air_drag": 4.0}
    assert coarse_grained(out, 0.5) == pytest.approx(fine)   # and back
    assert coarse_grained({"psd_width": 1.3, "aspect_ratio": 2.0}, 3.0,
                          common.PARAMETERS) == {"psd_width": 1.3, "aspect_ratio": 2.0}
    with pytest.raises(ValueError, match="coarse-graining ratio must be > 0, got 0"):
        coarse_grained(fine, 0.0)
    with pytest.raises(ValueError, match="unknown parameter 'psd_width'"):
        coarse_grained({"psd_width": 1.0}, 2.0, PARAMETERS)


def test_preset_names():
    tiny = heap.get_preset("tiny")
    cg = heap.get_preset("tiny:cg1.5")
    assert (cg.name, cg.coarse_grain) == ("tiny:cg1.5", 1.5)
    assert np.allclose(cg.sizes.diameters, np.asarray(tiny.sizes.diameters) * 1.5)
    assert cg.dt == pytest.approx(tiny.dt * 1.5)
    assert (cg.lift_speed, cg.fill_level) == (tiny.lift_speed, tiny.fill_level)
    again = cg.coarse_grained(2.0)
    assert (again.name, again.coarse_grain) == ("tiny:cg3", 3.0)
    for bad, msg in (("tiny:cg0", "must be a number > 0"), ("tiny:cgx", "got 'x'"),
                     ("huge:cg2", "unknown preset 'huge:cg2'")):
        with pytest.raises(ValueError, match=msg):
            heap.get_preset(bad)
    assert finer_preset("heap", "tiny:cg1.5") == "tiny"     # the resolution check's
    assert finer_preset("heap", "tiny") == "small"
    sets = common.parameter_sets([{"surface_energy": 0.01}], cg)
    assert sets[0]["surface_energy"] == pytest.approx(0.015)
    assert common.parameter_sets(sets, cg)[0]["surface_energy"] == pytest.approx(0.015)


def test_air_drag_rule_keeps_the_terminal_velocity():
    """Spheres of 1 mm with air drag 3e4 x still air fall at about 1 mm/s (Re 0.07);
    spheres of 2 mm fall at the same speed with the rule's 4 x the drag, to within the
    Reynolds correction's share (1.5 % here; each speed is its drag balance's, 0.5 %),
    and about 4 times faster without it."""
    mat = Material(5e6, 0.3, 1000.0)
    drag = 3.0e4
    speeds, balanced = [], []
    for r, a in ((0.5e-3, drag), (1.0e-3, coarse_grained({"air_drag": drag}, 2.0)["air_drag"]),
                 (1.0e-3, drag)):
        b = ModelBuilder()
        b.add_world([[0.0, 0.0, 0.5]], [r], material=mat, law=ContactLaw(),
                    body=BodyForces(air_drag=a), box=((-1, -1, -1), (1, 1, 1)))
        sim = Simulation(b.finalize(), dt=1e-5)
        sim.run(0.005)   # about 50 time constants
        speeds.append(-sim.velocities()[0, 2])
        m, d, mu = mat.density * 4 / 3 * math.pi * r**3, 2 * r, 1.81e-5

        def balance(u):
            return a * 3 * math.pi * mu * d * u * (1 + 0.15 * (1.204 * u * d / mu)**0.687) - m * 9.81

        balanced.append(brentq(balance, 1e-12, 10.0))
    assert speeds == pytest.approx(balanced, rel=0.005)
    fine, scaled, unscaled = speeds
    assert scaled == pytest.approx(fine, rel=0.02)
    assert unscaled / fine == pytest.approx(4.0, rel=0.1)


def _angles(preset, sets):
    recs = heap.run_heap_batch([s for s in sets for _ in SEEDS], preset=preset,
                               seeds=SEEDS * len(sets), device="cpu")
    a = np.array([r["angle_of_repose_deg"] for r in recs]).reshape(len(sets), len(SEEDS))
    return a, recs


def _effect(a, i):
    """Effect of set i over set 0 [deg] and its standard error (seed spread)."""
    d = a[i].mean() - a[0].mean()
    se = math.sqrt((a[i].var(ddof=1) + a[0].var(ddof=1)) / len(SEEDS))
    return d, se


@pytest.fixture(scope="module")
def heaps():
    fine_preset = heap.get_preset("tiny")
    coarse_preset = heap.get_preset(f"tiny:cg{K:g}")
    unscaled_preset = fine_preset.with_(sizes=coarse_preset.sizes, dt=coarse_preset.dt)
    sets = [BASE, dict(BASE, surface_energy=GAMMA), dict(BASE, ced=CED)]
    fine, _ = _angles(fine_preset, sets)
    scaled, recs = _angles(coarse_preset, sets)
    jkr, _ = _angles(unscaled_preset, sets[1:2])   # its base model is the scaled one's
    unscaled = np.vstack([scaled[0], jkr[0]])
    print(f"\nheap angles (deg, {len(SEEDS)} seeds) base / JKR {GAMMA} / CED {CED:g}:"
          f"\n  tiny {fine.mean(1).round(2)}\n  tiny:cg{K:g} {scaled.mean(1).round(2)}"
          f"\n  1.5x spheres, gamma unscaled {unscaled.mean(1).round(2)}")
    return fine, scaled, unscaled, recs


def test_records_give_the_material_values(heaps):
    rec = heaps[3][len(SEEDS)]
    assert rec["preset"] == "tiny:cg1.5" and rec["coarse_grain"] == 1.5
    assert rec["parameters"]["surface_energy"] == GAMMA
    assert rec["coarse_grained_parameters"]["surface_energy"] == pytest.approx(GAMMA * K)


def test_scaled_surface_energy_brings_the_heap_closer(heaps):
    """JKR: with the rule's k gamma the coarse heap's cohesion effect comes closer to the
    fine one's than with gamma unscaled, the two differing by over 3 standard errors (measured, 3 seeds:
    fine +10.7 deg, rule +6.2, unscaled +1.5). The rule recovers about 60 % of the
    effect, not all: the coarse heap, steeper by itself, responds less.  (The fine
    heaps' noise is common to both distances, so the coarse effects are compared.)"""
    fine, scaled, unscaled, _ = heaps
    df, sf = _effect(fine, 1)
    ds, ss = _effect(scaled, 1)
    du, su = _effect(unscaled, 1)
    assert abs(ds - df) < abs(du - df)
    assert ds > du + 3 * math.hypot(ss, su)      # the two coarse effects differ: the rule


def test_unchanged_ced_keeps_the_cohesion_effect(heaps):
    """SJKR: the same CED raises the coarse heap as much as the fine one (within 2.5
    standard errors): its force already grows as k^2 with the contact area."""
    fine, scaled, _, _ = heaps
    df, sf = _effect(fine, 2)
    ds, ss = _effect(scaled, 2)
    assert df > 3 * sf
    assert abs(ds - df) < 2.5 * math.hypot(sf, ss)
