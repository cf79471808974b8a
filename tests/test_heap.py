"""Tests of the GranuHeap twin (twins.heap) at the tiny preset, on Warp's CPU device.

One batch of 13 worlds carries the physics checks: five seeds of the default set
(e 0.5, mu_s 0.5, mu_r 0.1, CED 0) for the seed-to-seed spread, rolling friction 0.01
and 0.4, CED 3e4 J/m^3, restitution 0.1 and 0.9, sliding friction 0.05, 0.3 and 0.9
(e 0.1 needs a smaller time step and runs as its own simulation).  Run with ``-s`` to see
the angles, the spread and the wall times.  The synthetic-cone test of the measurement
itself is in test_measure.py.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from demwarp import io
from twins import common
from twins import heap

# one worker runs the module, so its module fixture (the expensive batch) runs once
pytestmark = pytest.mark.xdist_group("heap")

BASE = {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.1, "ced": 0.0}
SETS = [BASE] * 5 + [{"mu_r": 0.01}, {"mu_r": 0.4}, {"ced": 3.0e4},
                     {"restitution": 0.1}, {"restitution": 0.9},
                     {"mu_s": 0.05}, {"mu_s": 0.3}, {"mu_s": 0.9}]
SEEDS = [0, 1, 2, 3, 4, 0, 0, 0, 0, 0, 0, 0, 0]
REQUIRED = ("angle_of_repose_deg", "angle_of_repose_views_deg", "heap_height_mm", "n_particles",
            "parameters", "preset", "seed", "simulated_s", "wall_s", "device")


@pytest.fixture(scope="module")
def batch():
    t0 = time.perf_counter()
    recs = heap.run_heap_batch(SETS, "tiny", SEEDS, device="cpu")
    wall = time.perf_counter() - t0
    print(f"\nGranuHeap tiny batch: {len(recs)} worlds of {recs[0]['n_particles']} spheres in "
          f"one simulation, {max(r['simulated_s'] for r in recs):.2f} s simulated, "
          f"{wall:.1f} s wall on {recs[0]['device']}")
    for s, r in zip(SETS, recs):
        print(f"  {common.parse_parameters(s)} seed {r['seed']}: {r['angle_of_repose_deg']:.2f} deg "
              f"(views sd {r['angle_of_repose_std_deg']:.2f}), height {r['heap_height_mm']:.2f} mm, "
              f"heap {r['heap_mass_g']:.2f} g of {r['fill_mass_g']:.2f} g, "
              f"at rest at {r['t_rest_s']:.2f} s")
    return recs


def angle(recs, i):
    return recs[i]["angle_of_repose_deg"]


def spread(recs):
    return heap.seed_spread(recs[:5])


def test_records_complete(batch):
    for r in batch:
        assert r["status"] == "ok", r["reason"]
        for key in REQUIRED:
            assert key in r
        assert r["preset"] == "tiny" and r["device"] == "cpu"
        assert len(r["angle_of_repose_views_deg"]) == 16
        assert 5.0 < r["angle_of_repose_deg"] < 75.0
        assert 0 < r["heap_mass_g"] < r["fill_mass_g"]
        assert r["runoff_mass_g"] > 0  # the support holds less than the tube did
        # what is neither on the support nor removed is a sphere or two still falling
        assert r["tube_retained_mass_g"] == 0.0  # nothing sticks to a cohesionless tube
        missing = r["fill_mass_g"] - r["heap_mass_g"] - r["runoff_mass_g"]
        assert -1e-9 <= missing < 0.01 * r["fill_mass_g"]
        assert r["t_lift_start_s"] < r["t_cleared_s"] < r["t_rest_s"] == r["simulated_s"]
        assert r["fill_at_rest"]
        # the heap stands on the support and reaches up to about b/2 tan(angle)
        cone = 20.0 * math.tan(math.radians(r["angle_of_repose_deg"]))
        assert 0.3 * cone < r["heap_height_mm"] < 2.0 * cone
    # the same seed and parameters give the same fill whatever the other worlds do
    assert batch[0]["fill_mass_g"] == batch[5]["fill_mass_g"]


def test_seed_to_seed_spread(batch, record_property):
    s = spread(batch)
    print(f"\nseed-to-seed spread over seeds {s['seeds']}: mean {s['mean_deg']:.2f} deg, "
          f"sd {s['std_deg']:.2f} deg (angles {np.round(s['angles_deg'], 2).tolist()}); "
          f"the study saw 0.03-0.27 deg at 1.1 mm with many more spheres")
    record_property("heap_tiny_seed_sd_deg", s["std_deg"])
    record_property("heap_tiny_seed_mean_deg", s["mean_deg"])
    assert 0.0 < s["std_deg"] < 2.0
    assert len(set(np.round(s["angles_deg"], 6))) == 5  # seeds do change the fill


def test_angle_rises_with_rolling_friction(batch):
    sd = spread(batch)["std_deg"]
    low, mid, high = angle(batch, 5), spread(batch)["mean_deg"], angle(batch, 6)
    assert low + 3 * sd < mid < high - 3 * sd
    assert high - low > 15.0


def test_angle_rises_with_cohesion(batch):
    sd = spread(batch)["std_deg"]
    assert angle(batch, 7) > spread(batch)["mean_deg"] + max(3 * sd, 3.0)


def test_sliding_friction_saturates_above_about_0_3(batch):
    """The reference study's finding: the angle rises steeply with mu_s up to about 0.3
    and hardly above it (measured at tiny: 17.2, 30.2, 32.5 deg at 0.05, 0.3, 0.9)."""
    low, mid, high = angle(batch, 10), angle(batch, 11), angle(batch, 12)
    sd = spread(batch)["std_deg"]
    assert mid - low > 3.0 * max(high - mid, 3 * sd)
    assert abs(high - spread(batch)["mean_deg"]) < max(3.0, 4 * sd)


def test_restitution_has_little_effect(batch):
    e01, e09 = angle(batch, 8), angle(batch, 9)
    rolling = angle(batch, 6) - angle(batch, 5)
    mean = spread(batch)["mean_deg"]
    assert abs(e01 - e09) < 0.2 * rolling
    for a in (e01, e09):
        assert abs(a - mean) < 4.0


def test_cli_json_and_out(tmp_path, capsys, cli_json, batch):
    rec, wall = cli_json(["twin", "heap", "--preset", "tiny", "--device", "cpu", "--seed", "0",
                          "--json", "--out", str(tmp_path)], REQUIRED)
    assert rec["parameters"] == BASE and rec["seed"] == 0
    # a world gives the same result alone as in a batch
    assert rec["angle_of_repose_deg"] == pytest.approx(batch[0]["angle_of_repose_deg"], abs=1e-9)
    pngs = sorted(tmp_path.glob("heap_view_*.png"))
    assert len(pngs) == 16
    snap = io.read_snapshot(tmp_path / "heap.vtu")
    assert snap["step"] == round(rec["simulated_s"] / rec["dt_s"])
    assert (tmp_path / "heap_walls.vtu").exists() and (tmp_path / "heap_overview.png").exists()
    mass_g = 1000.0 * 4.0 / 3.0 * math.pi * (snap["radius"] ** 3).sum() * 1e3
    assert mass_g == pytest.approx(rec["heap_mass_g"], rel=0.02)
    assert np.all(snap["position"][:, 2] > 0)
    with capsys.disabled():
        print(f"\nGranuHeap tiny, one world from the command line: "
              f"{rec['angle_of_repose_deg']:.2f} deg, {rec['simulated_s']:.2f} s simulated, "
              f"{rec['wall_s']:.1f} s in the twin, {wall:.1f} s with the outputs")


def test_timeout_reports_no_number():
    p = heap.get_preset("tiny").with_(time_limit=0.05)
    rec = heap.run_heap({}, p, 0, device="cpu")
    assert rec["status"] == "timeout"
    assert "time limit" in rec["reason"]
    assert math.isnan(rec["angle_of_repose_deg"])
    assert common.to_jsonable(rec)["angle_of_repose_deg"] is None


@pytest.mark.parametrize("params, word", [
    ({"restitution": 0.0}, "restitution"), ({"restitution": 1.5}, "restitution"),
    ({"mu_s": -0.1}, "mu_s"), ({"mu_r": -1}, "mu_r"), ({"ced": -1.0}, "ced"),
    ({"mu_s": float("nan")}, "mu_s"), ({"friction": 0.3}, "friction"),
])
def test_bad_parameters(params, word):
    with pytest.raises(ValueError, match=word):
        heap.run_heap(params, "tiny", device="cpu")


def test_bad_preset_and_options(capsys):
    with pytest.raises(ValueError, match="huge"):
        heap.run_heap({}, "huge", device="cpu")
    with pytest.raises(ValueError, match="lift speed must be > 0 mm/s"):
        heap.run_heap({}, "tiny", lift_speed=-0.01, device="cpu")
    with pytest.raises(ValueError, match="seed"):
        heap.run_heap_batch([{}], "tiny", [-1], device="cpu")
    assert heap.cli(["--preset", "tiny", "--cor", "1.5", "--json"]) == 2
    err = capsys.readouterr()
    assert "restitution" in err.err and err.out == ""


def test_out_that_is_a_file_is_refused_before_simulating(tmp_path, capsys, monkeypatch):
    def must_not_run(*args, **kwargs):
        raise AssertionError("simulated although --out is a file")

    monkeypatch.setattr(heap, "run_heap_batch", must_not_run)
    target = tmp_path / "result.txt"
    target.write_text("keep me")
    assert heap.cli(["--preset", "tiny", "--json", "--out", str(target)]) == 2
    err = capsys.readouterr()
    assert "is a file, not a folder" in err.err and err.out == ""
    assert target.read_text() == "keep me"
    # the extension flags come from the catalogue
    assert heap.cli(["--preset", "tiny", "--rolling-damping", "-1", "--json"]) == 2
    assert "rolling_damping must be >= 0, got -1" in capsys.readouterr().err


def test_presets_state_what_they_change():
    paper = heap.get_preset("paper")
    assert paper.sizes.volume_weighted_mean() == pytest.approx(1.1e-3)
    assert (paper.density, paper.youngs, paper.poisson, paper.dt) == (1000.0, 5e6, 0.3, 1e-5)
    assert paper.lift_speed == 0.005
    assert paper.changes(paper) == {}
    for name in ("small", "tiny"):
        p = heap.get_preset(name)
        ch = p.changes(paper)
        assert "sizes" in ch and p.note
        assert heap.heap_count(p) < heap.heap_count(paper)
    assert "lift_speed" in heap.get_preset("tiny").changes(paper)


# ------------------------------------------------------------------ twins.common (shared)
def test_common_parameters_and_json():
    p = common.parse_parameters({"mu_r": 0.2}, ced=1e4, restitution=None)
    assert p == {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.2, "ced": 1e4}
    assert common.contact_law(p).mu_r == 0.2 and common.wall_law(p).cohesion is False
    with pytest.raises(ValueError, match="restitution"):
        common.parse_parameters(restitution="high")
    assert common.seed_list(3, 2) == [3, 3]
    with pytest.raises(ValueError, match="2 seeds for 3"):
        common.seed_list([1, 2], 3)
    j = common.to_jsonable({"a": np.float32(1.5), "b": [np.nan, np.inf], "c": np.arange(2),
                       "d": np.bool_(True)})
    assert json.loads(json.dumps(j)) == {"a": 1.5, "b": [None, None], "c": [0, 1], "d": True}
    ns = common.add_common_arguments(__import__("argparse").ArgumentParser(), heap.PRESETS).parse_args(
        ["--preset", "tiny", "--cor", "0.3", "--mu-s", "0.2", "--mu-r", "0.05", "--ced", "2e4",
         "--seed", "7", "--device", "cpu", "--json", "--out", "x"])
    assert common.parameters_from_args(ns) == {"restitution": 0.3, "mu_s": 0.2, "mu_r": 0.05,
                                          "ced": 2e4}
    assert (ns.preset, ns.seed, ns.device, ns.json, ns.out) == ("tiny", 7, "cpu", True, "x")


def test_common_pour_and_settle():
    law = common.contact_law({})
    sizes = common.narrow_distribution(3e-3)
    sim, rest = common.pour_tube([150, 150], sizes, heap.get_preset("tiny").material, [law, law],
                            [1, 2], tube_radius=0.01, threshold=1e-9, time_limit=1.0, dt=4e-5,
                            device="cpu")
    assert rest.all_at_rest and np.all(rest.time_s <= 1.0)
    for w in range(2):
        x, r = sim.positions(w), sim.radii(w)
        assert sim.active(w).all()
        assert np.all(np.hypot(x[:, 0], x[:, 1]) + r < 0.01 + 0.05 * r)
        h = common.surface_height(x, r, tube_radius=0.01, cell=3e-3)
        phi = (4 / 3 * math.pi * r**3).sum() / (math.pi * 0.01**2 * h)
        assert 0.4 < phi < 0.7
    # the time limit is honoured and reported
    sim, rest = common.pour_tube(150, sizes, heap.get_preset("tiny").material, [law], 1,
                            tube_radius=0.01, threshold=1e-30, time_limit=0.06, dt=4e-5,
                            device="cpu")
    assert not rest.all_at_rest and math.isnan(rest.time_s[0])
    assert sim.time == pytest.approx(0.06)


def test_powder_sticking_to_the_tube_is_measured():
    """Wall cohesion of 4e4 J/m^3 (``micro``, 3 seeds): powder sticks to the tube's wall
    and rises with it.  The tube still clears the heap (what it carries is not the heap),
    so the heap is measured; what the tube holds at the end is a measure of its own,
    2-2.5 g of the 9 g fill when this was written.  The masses balance once the few
    spheres held at the support's rim (centre just beyond its edge, stuck to it: the wall
    cohesion acts on every wall) are counted."""
    density = heap.get_preset("micro").density
    sets = [dict(common.DEFAULT_PARAMETERS, mu_r=0.15, wall_ced=4e4)] * 3
    for r in heap.run_heap_batch(sets, preset="micro", seeds=[100, 101, 102]):
        assert r["status"] == "ok", r["reason"]
        assert 0.1 * r["fill_mass_g"] < r["tube_retained_mass_g"] < 0.5 * r["fill_mass_g"]
        assert 0 < r["heap_mass_g"] and np.isfinite(r["angle_of_repose_deg"])
        x, rad = r["final"]["positions"], r["final"]["radii"]
        rho = np.hypot(x[:, 0], x[:, 1])
        off = ~((rho < heap.SUPPORT_RADIUS) & (x[:, 2] > 0))
        assert np.all((rho[off] < heap.SUPPORT_RADIUS + rad[off]) & (x[off, 2] > -rad[off]))
        rim_g = float((density * 4 / 3 * np.pi * rad[off] ** 3).sum()) * 1e3
        missing = (r["fill_mass_g"] - r["heap_mass_g"] - r["runoff_mass_g"]
                   - r["tube_retained_mass_g"] - rim_g)
        assert abs(missing) < 0.01 * r["fill_mass_g"]
