"""The Xie 2021 funnel twin at ``tiny`` and its two angle definitions: the Gaussian
profile fit of the seed (eq. 3) and flank lines, checked on known profiles and on the
simulated heaps (the angle rises with rolling friction, both ways, in every view)."""

import math

import numpy as np
import pytest

from twins import TWINS, funnel, measure

pytestmark = pytest.mark.xdist_group("funnel")


def test_profile_angles_of_known_shapes():
    u = np.linspace(-0.05, 0.05, 401)
    cone = np.maximum(0.03 - np.abs(u) * math.tan(math.radians(30)), 0)
    assert measure.flank_line_angle(u, cone) == pytest.approx(30.0, abs=1e-9)
    # a Gaussian profile: the tangent at its inflection point, the seed's eq. 3
    a, w = 1e-3, 0.02
    gauss = a / (w * math.sqrt(math.pi / 2)) * np.exp(-2 * u**2 / w**2)
    expected = math.degrees(math.atan(4 * a / (w * w * math.sqrt(2 * math.e * math.pi))))
    assert measure.gaussian_profile_angle(u, gauss)["angle_deg"] == pytest.approx(expected,
                                                                                 rel=1e-6)
    # a stray sphere beside the heap does not enter the fit
    stray = gauss.copy()
    stray[5:8] = 0.004
    stray[8:20] = 0.0
    assert measure.gaussian_profile_angle(u, stray)["angle_deg"] == pytest.approx(expected,
                                                                                 rel=1e-3)


def test_xie_distribution_is_the_seeds():
    d = funnel.xie_distribution()
    assert d.mean() == pytest.approx(3.75e-3, rel=1e-3)
    assert 0.7 * 3.75e-3 <= d.d_min and d.d_max <= 1.2 * 3.75e-3


@pytest.fixture(scope="module")
def records():
    return funnel.TWIN.run_batch([{"mu_r": 0.1}, {"mu_r": 0.3}], preset="tiny", seeds=[0, 0])


def test_angle_rises_with_rolling_friction_both_ways(records):
    low, high = records
    for rec in records:
        assert rec["status"] == "ok" and rec["left_in_funnel"] == 0
        assert len(rec["angle_of_repose_views_deg"]) == 4
        assert np.ptp(rec["angle_of_repose_views_deg"]) < 8.0      # views agree
    assert high["angle_of_repose_deg"] > low["angle_of_repose_deg"] + 2.0
    assert high["angle_of_repose_line_deg"] > low["angle_of_repose_line_deg"] + 2.0


def test_registered_behind_the_protocol(records):
    assert TWINS["funnel"] is funnel.TWIN
    flat = funnel.flatten(records[0])
    assert flat["angle_of_repose_line_views_deg"][2] == "view"
    with pytest.raises(ValueError, match="no operating conditions"):
        funnel.TWIN.run_batch([{}], conditions={"rpm": [10]})


def test_out_writes_the_figure_and_vtk(records, tmp_path):
    from demwarp import io

    paths = funnel.write_outputs(records[0], tmp_path)
    assert [p.suffix for p in paths] == [".png", ".vtu", ".vtu"]
    assert all(p.stat().st_size > 0 for p in paths)
    snap = io.read_snapshot(paths[1])
    assert len(snap["radius"]) == len(records[0]["final"]["radii"])
