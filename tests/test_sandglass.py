"""The Adilet 2021 sandglass twin: its measures on known signals and shapes, the seed's
fill, and at ``tiny`` its records and the signs of the seed's CCD that ``tiny`` resolves."""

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


LEVELS = {"base": {"mu_s": 0.15, "mu_r": 0.05}, "mu_s": {"mu_s": 0.6, "mu_r": 0.05},
          "mu_r": {"mu_s": 0.15, "mu_r": 0.3}}
"""The seed's two friction factors, each raised on its own from a low base (e 0.5); wider
than the seed's CCD (A 0.1-0.5, B 0.05-0.25), so that their effects at ``tiny`` stand
above the seed-to-seed spread."""
SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def levels():
    """Each level with fill seeds 0-3 at ``tiny``: the measures' means per level, and
    the records."""
    sets = [dict(LEVELS[k], restitution=0.5) for k in LEVELS for _ in SEEDS]
    recs = sandglass.TWIN.run_batch(sets, preset="tiny", seeds=list(SEEDS) * len(LEVELS))
    means = {}
    for i, k in enumerate(LEVELS):
        mine = recs[i * len(SEEDS):(i + 1) * len(SEEDS)]
        means[k] = {m: float(np.mean([r[m] for r in mine]))
                    for m in ("discharge_mass_g", "discharge_time_s", "angle_of_repose_deg",
                              "pile_height_mm")}
    return sets, recs, means


def test_the_seeds_signs_that_tiny_resolves(levels):
    """Measured (2026-12-16), means of seeds 0-3, base / mu_s 0.6 / mu_r 0.3: DM 22.61 /
    22.57 / 20.81 g, DT 1.17 / 1.15 / 0.84 s, AoR 17.6 / 21.2 / 18.9 deg, H 5.95 / 7.05 /
    6.86 mm; the seed-to-seed sd is about 0.5 g, 0.1 s, 2 deg and 0.6 mm. As in the seed's
    CCD: H rises with mu_s and with mu_r, the pile's AoR with mu_s, and DM falls with mu_r
    (more stays in the upper vessel's dead zone)."""
    m = levels[2]
    assert m["mu_s"]["pile_height_mm"] > m["base"]["pile_height_mm"] + 0.5
    assert m["mu_r"]["pile_height_mm"] > m["base"]["pile_height_mm"] + 0.4
    assert m["mu_s"]["angle_of_repose_deg"] > m["base"]["angle_of_repose_deg"] + 1.5
    assert m["mu_r"]["discharge_mass_g"] < m["base"]["discharge_mass_g"] - 1.0


@pytest.mark.xfail(strict=True, reason="at tiny the dead zone is 3 diameters wide: DM does "
                   "not follow mu_s, and DT falls with mu_r (less is discharged), where the "
                   "seed's DM falls and DT rises with both")
def test_the_seeds_signs_that_tiny_does_not_resolve(levels):
    """DM falls with mu_s, DT rises with mu_s and with mu_r (the seed's Table 5). At
    `small` on a GPU, DM falls with mu_s (p < 1e-5) and DT rises with it (p 0.03)
    (examples/response-surface/README.md)."""
    m = levels[2]
    assert m["mu_s"]["discharge_mass_g"] < m["base"]["discharge_mass_g"] - 0.3
    assert m["mu_s"]["discharge_time_s"] > m["base"]["discharge_time_s"]
    assert m["mu_r"]["discharge_time_s"] > m["base"]["discharge_time_s"]


def test_records(levels):
    sets, recs, _ = levels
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


def test_out_writes_the_figure_and_vtk(levels, tmp_path):
    from demwarp import io

    rec = levels[1][0]
    paths = sandglass.write_outputs(rec, tmp_path)
    assert [p.name for p in paths] == ["sandglass.png", "sandglass.vtu", "sandglass_walls.vtu"]
    assert len(io.read_snapshot(paths[1])["radius"]) == len(rec["final"]["radii"])
