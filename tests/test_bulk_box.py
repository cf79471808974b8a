"""The Kratos bulk-density box twin at ``tiny``: the load cell weighs what the box holds
(force balance), the correction of the particle density is the protocol's, the twin
runs behind the protocol and from the command line, bad input is refused."""

import math

import numpy as np
import pytest

from twins import TWINS, bulk_box

pytestmark = pytest.mark.xdist_group("bulk_box")


@pytest.fixture(scope="module")
def records():
    return bulk_box.TWIN.run_batch([{}, {"mu_s": 0.2, "mu_r": 0.02}], preset="tiny", seeds=[0, 0])


def test_the_load_cell_weighs_the_contents(records):
    for rec in records:
        assert rec["status"] == "ok"
        # mean vertical force of the walls over 0.3 s against the particles' weight
        assert rec["load_cell_mass_g"] == pytest.approx(rec["particle_mass_g"], rel=0.01)
        side = rec["side_mm"] * 1e-3
        assert rec["bulk_density_kg_m3"] == pytest.approx(
            rec["load_cell_mass_g"] * 1e-3 / side**3, rel=1e-12)
        # a random packing of spheres in a box of side 6 d: looser than 0.64
        assert 0.45 < rec["solid_fraction"] < 0.64
        assert rec["bulk_density_kg_m3"] == pytest.approx(
            rec["solid_fraction"] * rec["particle_density_kg_m3"], rel=0.02)


def test_less_friction_packs_denser(records):
    assert records[1]["solid_fraction"] > records[0]["solid_fraction"]


def test_the_correction_is_the_protocols():
    assert bulk_box.corrected_density(2500.0, 1800.0, 2000.0) == pytest.approx(2500 * 2000 / 1800)
    with pytest.raises(ValueError, match="measured bulk density must be > 0"):
        bulk_box.corrected_density(2500.0, 0.0, 2000.0)


def test_the_vibration_returns_the_box_to_its_start():
    p = bulk_box.get_preset("paper")
    moves = bulk_box._vibration(p)
    z, t_prev, v = 0.0, 0.0, 0.0
    peak = 0.0
    for m in moves:
        z += v * (m.time - t_prev)
        peak = max(peak, abs(z))
        t_prev, v = m.time, m.velocity[2]
    assert v == 0.0 and z == pytest.approx(0.0, abs=1e-12)
    assert peak == pytest.approx(p.vibration_mm * 1e-3, rel=1e-9)


def test_registered_and_on_the_command_line(cli_json):
    assert TWINS["bulk-box"] is bulk_box.TWIN
    rec, _ = cli_json(["twin", "bulk-box", "--preset", "tiny", "--json"],
                      ["bulk_density_kg_m3", "load_cell_mass_g", "solid_fraction"])
    assert rec["twin"] == "bulk-box" and math.isfinite(rec["bulk_density_kg_m3"])
    with pytest.raises(ValueError, match="no operating conditions"):
        bulk_box.TWIN.run_batch([{}], conditions={"rpm": [10]})
    flat = bulk_box.flatten(rec)
    assert flat["bulk_density_kg_m3"][1] == "kg m-3" and np.isfinite(flat["bulk_density_kg_m3"][0])


def test_out_writes_the_figure_and_vtk(records, tmp_path):
    from demwarp import io

    paths = bulk_box.write_outputs(records[0], tmp_path)
    assert [p.suffix for p in paths] == [".png", ".vtu", ".vtu"]
    assert all(p.stat().st_size > 0 for p in paths)
    snap = io.read_snapshot(paths[1])
    assert len(snap["radius"]) == len(records[0]["final"]["radii"])
