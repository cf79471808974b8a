"""The Adilet 2021 discharge-drop twin: its rig, the drum's metering (a resting drum holds
the material), and at ``tiny`` the rise of CH with the particle-material restitution that
the seed's CCD found."""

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
    # the hole: the right wall ends 10 mm above the drum's surface under it, 15 mm before
    # the drum's top (upstream, -x), where the surface still rises towards the top
    right = walls["hopper right"]
    low_end = right.origin[2] - right.half_height * math.sin(math.radians(60))
    low_x = right.origin[0] - right.half_height * math.cos(math.radians(60))
    assert low_x == pytest.approx(-p.hole_offset) and low_x < 0
    surface = p.drum_height + math.sqrt(p.drum_radius**2 - p.hole_offset**2)
    assert low_end - surface == pytest.approx(p.hole)
    # the left wall stands on the drum 2 half_width further upstream, reaching into it
    left = walls["left wall"]
    assert left.origin[0] == pytest.approx(-p.hole_offset - 2 * p.half_width)
    assert left.origin[2] - left.half_height < p.drum_height + math.sqrt(
        p.drum_radius**2 - left.origin[0]**2)
    assert p.count() * p.density * p.sizes.mean_volume() == pytest.approx(1.640, rel=1e-4)
    assert set(discharge_drop.TARGETS) == set(discharge_drop.RIG_MATERIALS)


@pytest.fixture(scope="module")
def restitutions():
    """The particle-wall restitution at 0.45 and 0.7 (the seed's F), the particle-drum
    mu_s 0.35, the particles at the sandglass's optimum, seed 0, at ``tiny``."""
    sets = [dict(discharge_drop.SANDGLASS_OPTIMUM, wall_mu_s=0.35, wall_restitution=e)
            for e in (0.45, 0.7)]
    return discharge_drop.TWIN.run_batch(sets, preset="tiny", seeds=[0, 0])


def test_collision_height_rises_with_the_restitution(restitutions):
    """Measured with the metering container (2026-12-16): CH 10.47, 10.49, 10.51 and
    10.49 mm at e 0.45 (seeds 0-3, 44-60 rebounds) and 19.80 mm at e 0.7 (seed 0): a rise
    of 9.3 mm against a seed-to-seed spread of 0.04 mm; the seed's Table 8 finds CH driven
    by F alone (184 to 336 mm from F 0.3 to 0.7)."""
    low, high = restitutions
    for rec in restitutions:
        assert rec["status"] == "ok", rec["reason"]
        assert rec["rebounds"] >= 12 and rec["discharge_rate_g_s"] > 0
        assert rec["discharge_time_s"] == pytest.approx(rec["fill_mass_g"]
                                                        / rec["discharge_rate_g_s"])
    assert high["collision_height_mm"] > low["collision_height_mm"] + 5.0
    assert TWINS["discharge-drop"] is discharge_drop.TWIN
    assert discharge_drop.flatten(high)["collision_height_mm"][1] == "mm"


def test_a_resting_drum_holds_the_material(restitutions):
    """The metering: with the drum at rest the plug opens but the material stays (the
    heap beyond the hole stands on the drum's top); the same fill, the drum turning at
    10 rpm, discharges. Measured (2026-12-16, seed 0, the default particle-wall restitution):
    at rest 0.011 g/s (one sphere in
    the 2 s window) at mu_s 0.35 and nothing at 0.15; turning, 0.93 g/s (about 30
    spheres a second)."""
    resting = discharge_drop.get_preset("tiny").with_(rpm=0.0)
    params = restitutions[0]["parameters"]
    rec = discharge_drop.run_drop_batch([params], resting, seeds=0)[0]
    sphere_g = rec["fill_mass_g"] / rec["n_particles"]
    assert rec["discharge_rate_g_s"] * resting.record_s <= 2 * sphere_g
    assert restitutions[0]["discharge_rate_g_s"] * resting.record_s > 20 * sphere_g


def test_out_writes_the_figure_and_vtk(restitutions, tmp_path):
    paths = discharge_drop.write_outputs(restitutions[1], tmp_path)
    assert [p.name for p in paths] == ["discharge_drop.png", "discharge_drop.vtu",
                                       "discharge_drop_walls.vtu"]
