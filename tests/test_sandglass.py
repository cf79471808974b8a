"""The Adilet 2021 sandglass twin: its measures on known signals and shapes, the seed's
fill, and its records at ``tiny``."""

import math

import numpy as np
import pytest

from twins import TWINS, measure, sandglass

pytestmark = pytest.mark.xdist_group("sandglass")


def test_edge_band_angle_of_a_cone():
    u = np.linspace(-0.04, 0.04, 801)
    cone = (0.04 - np.abs(u)) * math.tan(math.radians(29.26))
    assert measure.edge_band_angle(u, cone, 0.04, 0.004, 0.03) == pytest.approx(29.26, abs=1e-9)
    # a flattened top (the stream's crater) outside the band changes nothing
    crater = np.minimum(cone, 0.8 * cone.max())
    assert measure.edge_band_angle(u, crater, 0.04, 0.004, 0.03) == pytest.approx(29.26,
                                                                                 abs=1e-9)
    with pytest.raises(ValueError, match="near < far"):
        measure.edge_band_angle(u, cone, 0.04, 0.03, 0.004)


def test_discharge_times_from_the_signals():
    t = 0.02 * np.arange(1, 51)
    upper = np.where(t < 0.2, 100.0, np.maximum(100.0 - 200.0 * (t - 0.19), 60.0))
    # the content falls in the intervals ending at 0.20 s to 0.40 s (where it reaches 60)
    assert sandglass._camera_time(t, upper) == pytest.approx(0.40 - 0.20 + 0.02)
    assert math.isnan(sandglass._camera_time(t, np.full_like(t, 100.0)))
    load = np.where(t < 0.24, 0.0, 35.0 + 5.0 * np.sin(40 * t))      # fluctuates ...
    load[t > 0.6] = 35.0                                              # ... then settles
    # from the sample before the first load to the last one off the final reading
    last_off = t[(np.abs(load - 35.0) > 0.7)][-1]
    assert sandglass._load_cell_time(t, load, 35.0, 0.03) == pytest.approx(last_off - 0.22)


def test_the_seeds_fill():
    d = sandglass.adilet_distribution()
    assert np.allclose(np.array(d.diameters) * 1e3, np.arange(1.0, 5.01, 0.5))
    paper = sandglass.PRESETS["paper"]
    particle = paper.density * d.mean_volume()
    # the seed's 40,000 spheres of its classes weigh 1294 g, not its 1837 g; the twin
    # keeps the 1837 g (the measures are masses)
    assert 40000 * particle == pytest.approx(1.294, abs=0.002)
    assert paper.count() * particle == pytest.approx(1.837, rel=1e-4)
    assert paper.youngs == pytest.approx(2 * 1.24e7 * 1.25)


@pytest.fixture(scope="module")
def corners():
    """Two corners of the seed's CCD: mu_s (A) and mu_r (B) both low, both high (e 0.4).
    Their differences are not asserted: at ``tiny`` the upper vessel's dead zone is only
    about 3 diameters wide and the pile 2 high, so the seed-to-seed spread (measured
    with 3 seeds at the 4 corners: DM 0.5 g, AoR 2-4 deg, H 0.5 mm) hides the CCD's
    effects; they are shown at ``small`` on a GPU (README)."""
    sets = [{"mu_s": 0.2, "mu_r": 0.05, "restitution": 0.4},
            {"mu_s": 0.6, "mu_r": 0.25, "restitution": 0.4}]
    return sets, sandglass.TWIN.run_batch(sets, preset="tiny", seeds=[0, 0])


def test_records(corners):
    sets, recs = corners
    assert TWINS["sandglass"] is sandglass.TWIN
    for rec in recs:
        assert rec["status"] == "ok", rec["reason"]
        assert 0 < rec["discharge_mass_g"] < rec["fill_mass_g"]
        assert len(rec["angle_of_repose_views_deg"]) == 4
        # the camera and the load cell time the same discharge
        assert rec["discharge_time_load_cell_s"] == pytest.approx(rec["discharge_time_s"],
                                                                  abs=0.25)
    flat = sandglass.flatten(recs[0])
    assert flat["discharge_mass_g"][1] == "g"
    assert flat["angle_of_repose_views_deg"][2] == "view"


def test_out_writes_the_figure_and_vtk(corners, tmp_path):
    from demwarp import io

    rec = corners[1][0]
    paths = sandglass.write_outputs(rec, tmp_path)
    assert [p.name for p in paths] == ["sandglass.png", "sandglass.vtu", "sandglass_walls.vtu"]
    assert len(io.read_snapshot(paths[1])["radius"]) == len(rec["final"]["radii"])
