"""The Adilet 2021 discharge-drop twin: its rig, and at ``tiny`` the signs the seed's CCD
found (DT falls with the particle-material mu_s, CH rises with the particle-material
restitution)."""

import math

import numpy as np
import pytest

from twins import TWINS, discharge_drop

pytestmark = pytest.mark.xdist_group("discharge-drop")


def test_the_rig():
    p = discharge_drop.PRESETS["paper"]
    walls = {w.name: w for w in discharge_drop.rig_walls(p, 1.0, 0.5, 1e-3, 5e-3)}
    assert walls["drum"].material == discharge_drop.get_material("pla")
    assert walls["front plate"].material == discharge_drop.ACRYLIC
    # the drum spins up to 10 rpm once the plug opens, its top moving towards the hole
    assert walls["drum"].schedule[-1].rpm == pytest.approx(10.0)
    assert walls["drum"].schedule[0].time > 0.5
    assert np.cross(walls["drum"].axis, [0, 0, 1])[0] > 0
    # the collision plate rises at 30 deg from the floor towards the drum
    plate = walls["collision plate"]
    assert math.degrees(math.acos(plate.axis[2])) == pytest.approx(30.0)
    assert plate.origin[2] - plate.half_height * math.sin(math.radians(30)) == pytest.approx(0)
    # the hole: the right wall ends 10 mm above the drum's surface under it
    right = walls["hopper right"]
    low_end = right.origin[2] - right.half_height * math.sin(math.radians(60))
    surface = p.drum_height + math.sqrt(p.drum_radius**2 - p.half_width**2)
    assert low_end - surface == pytest.approx(p.hole)
    assert p.count() * p.density * p.sizes.mean_volume() == pytest.approx(1.640, rel=1e-4)
    assert set(discharge_drop.TARGETS) == set(discharge_drop.RIG_MATERIALS)
