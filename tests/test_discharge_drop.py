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


@pytest.fixture(scope="module")
def restitutions():
    """The particle-wall restitution at 0.45 and 0.7 (the seed's F), the particles at the
    sandglass's optimum, seed 0, at ``tiny``."""
    sets = [dict(discharge_drop.SANDGLASS_OPTIMUM, wall_restitution=e) for e in (0.45, 0.7)]
    return discharge_drop.TWIN.run_batch(sets, preset="tiny", seeds=[0, 0])


def test_collision_height_rises_with_the_restitution(restitutions):
    """Measured with seeds 0-2 (2026-12-16): CH 11.5, 14.2, 12.0 mm at e 0.45 and 23.2,
    24.9, 23.4 mm at e 0.7 (125-171 rebounds each): a rise of 11.7 mm at seed 0 against
    a seed-to-seed spread of the rise of about 2 mm; the seed's Table 8 finds CH driven by
    F alone (184 to 336 mm from F 0.3 to 0.7)."""
    low, high = restitutions
    for rec in restitutions:
        assert rec["status"] == "ok", rec["reason"]
        assert rec["rebounds"] >= 12 and rec["discharge_rate_g_s"] > 0
        assert rec["discharge_time_s"] == pytest.approx(rec["fill_mass_g"]
                                                        / rec["discharge_rate_g_s"])
    assert high["collision_height_mm"] > low["collision_height_mm"] + 5.0
    assert TWINS["discharge-drop"] is discharge_drop.TWIN
    assert discharge_drop.flatten(high)["collision_height_mm"][1] == "mm"


def test_out_writes_the_figure_and_vtk(restitutions, tmp_path):
    paths = discharge_drop.write_outputs(restitutions[1], tmp_path)
    assert [p.name for p in paths] == ["discharge_drop.png", "discharge_drop.vtu",
                                       "discharge_drop_walls.vtu"]
