"""The Kratos poured-cone twin at ``tiny``: at least two views, the angle rises with
rolling friction, the protocol's rolling-friction search brackets its target, the
silhouette height of a known pile, and the twin behind the protocol and the CLI."""

import math

import numpy as np
import pytest

from twins import TWINS, poured_cone

pytestmark = pytest.mark.xdist_group("poured_cone")


@pytest.fixture(scope="module")
def records():
    return poured_cone.TWIN.run_batch([{"mu_r": 0.05}, {"mu_r": 0.3}], preset="tiny", seeds=[0, 0])


def test_angle_rises_with_rolling_friction_in_every_view(records):
    low, high = records
    for rec in records:
        assert rec["status"] == "ok"
        assert len(rec["angle_of_repose_views_deg"]) >= 2
        assert rec["angle_of_repose_deg"] == pytest.approx(
            np.mean(rec["angle_of_repose_views_deg"]))
        # the angle is the pile height over the plate radius
        assert math.tan(math.radians(rec["angle_of_repose_deg"])) == pytest.approx(
            rec["pile_height_mm"] / rec["plate_radius_mm"], rel=0.02)
    assert high["angle_of_repose_deg"] > low["angle_of_repose_deg"] + 2.0


def test_view_heights_of_a_known_pile():
    # three spheres stacked on the axis and one far off it
    x = np.array([[0, 0, 0.5], [0, 0, 1.5], [0, 0, 2.5], [5, 0, 9.0]])
    r = np.full(4, 0.5)
    h = poured_cone.view_heights(x, r, 2, band=1.0)
    # view 0 looks along y: the far sphere (x = 5) is off its axis; view 1 looks along x,
    # where the far sphere lies in line with the axis
    assert h[0] == pytest.approx(3.0)
    assert h[1] == pytest.approx(9.5)


def test_rolling_friction_search_brackets_the_target(records):
    target = 0.5 * (records[0]["angle_of_repose_deg"] + records[1]["angle_of_repose_deg"])
    res = poured_cone.rolling_friction_search({}, target, "tiny", 0, start=0.05, step=0.25,
                                              max_steps=2)
    angles = [r["angle_of_repose_deg"] for r in res["runs"]]
    assert angles[0] < target <= angles[-1]
    assert 0.05 < res["mu_r"] < 0.3
    with pytest.raises(ValueError, match="target angle must be in"):
        poured_cone.rolling_friction_search({}, 95.0)


def test_registered_and_on_the_command_line(cli_json):
    assert TWINS["poured-cone"] is poured_cone.TWIN
    rec, _ = cli_json(["twin", "poured-cone", "--preset", "tiny", "--json"],
                      ["angle_of_repose_deg", "angle_of_repose_views_deg", "pile_height_mm"])
    flat = poured_cone.flatten(rec)
    assert flat["angle_of_repose_views_deg"][2] == "view"
    with pytest.raises(ValueError, match="no operating conditions"):
        poured_cone.TWIN.run_batch([{}], conditions={"rpm": [10]})


def test_out_writes_the_figure_and_vtk(records, tmp_path):
    from demwarp import io

    paths = poured_cone.write_outputs(records[0], tmp_path)
    assert [p.suffix for p in paths] == [".png", ".vtu", ".vtu"]
    assert all(p.stat().st_size > 0 for p in paths)
    snap = io.read_snapshot(paths[1])
    assert len(snap["radius"]) == len(records[0]["final"]["radii"])
