"""Tests of the GranuFlow twin (twins.flow) at the tiny preset, on Warp's CPU device.

One simulation of eight worlds carries the physics checks: the default set (e 0.5, mu_s
0.5, mu_r 0.1, CED 0) and a cohesive one (CED 5e4 J/m^3), each over the tiny orifices 6,
18, 21 and 24 mm (3 mm spheres: 2, 6, 7 and 8 diameters).  Run with ``-s`` to see the
rates, fits and wall times.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from twins import common
from twins import flow

# one worker runs the module, so its module fixture (the expensive batch) runs once
pytestmark = pytest.mark.xdist_group("flow")

COHESIVE = {"ced": 5.0e4}
REQUIRED = ("orifice_mm", "mass_flow_g_s", "flowing", "beverloo_C", "beverloo_Dmin_mm",
            "bulk_density_kg_m3", "flowing_density_kg_m3", "n_particles", "parameters",
            "preset", "seed", "simulated_s", "wall_s", "device")


@pytest.fixture(scope="module")
def batch():
    t0 = time.perf_counter()
    recs = flow.run_flow_batch([{}, COHESIVE], "tiny", 0, device="cpu")
    wall = time.perf_counter() - t0
    print(f"\nGranuFlow tiny batch: 2 parameter sets x {len(recs[0]['orifice_mm'])} orifices "
          f"= {recs[0]['batch_size']} worlds of {recs[0]['n_particles']} spheres in one "
          f"simulation, {wall:.1f} s wall on {recs[0]['device']}")
    for r in recs:
        print(f"  {r['parameters']}: bulk density {r['bulk_density_kg_m3']:.0f} kg/m^3")
        for D, W, fl, why, rf in zip(r["orifice_mm"], r["mass_flow_g_s"], r["flowing"],
                                     r["flow_reason"], r["flowing_density_kg_m3"]):
            print(f"    D {D:4.1f} mm: {W:7.3f} g/s, flowing {fl} ({why}), "
                  f"flowing density {rf:.0f} kg/m^3")
        print(f"    Beverloo: ok {r['beverloo_ok']}, C {r['beverloo_C']:.1f} +/- "
              f"{r['beverloo_C_err']:.1f} kg/m^3, Dmin {r['beverloo_Dmin_mm']:.2f} +/- "
              f"{r['beverloo_Dmin_err_mm']:.2f} mm, c {r['beverloo_c']:.3f}, k "
              f"{r['beverloo_k']:.2f}; flowing-density c {r['beverloo_c_flowing']:.3f} "
              f"{r['beverloo_reason']}")
    return recs


def test_records_complete(batch):
    for r in batch:
        for key in REQUIRED:
            assert key in r
        assert r["status"] == "ok" and r["preset"] == "tiny" and r["device"] == "cpu"
        assert r["orifice_mm"] == [6.0, 18.0, 21.0, 24.0]
        assert r["fill_at_rest"]
        assert len(set(r["t_open_s"])) == 1  # the orifices of a set share one fill
        for t, m, W, fl in zip(r["mass_time"]["time_s"], r["mass_time"]["mass_g"],
                               r["mass_flow_g_s"], r["flowing"]):
            assert np.all(np.diff(t) > 0) and np.all(np.diff(m) >= 0)
            assert np.diff(t)[0] == pytest.approx(1.0 / 200.0)
            assert m[-1] <= r["fill_mass_g"] + 1e-9
            assert (W > 0) == fl  # no fitted number for an orifice that does not flow


def test_flow_rate_rises_as_d_to_five_halves(batch):
    r = batch[0]
    D = np.array(r["orifice_mm"])
    W = np.array(r["mass_flow_g_s"])
    fl = np.array(r["flowing"])
    assert fl.tolist() == [False, True, True, True]
    assert np.all(np.diff(W[fl]) > 0)
    d = r["d_particle_mm"]
    # exponent of W against D - 1.5 d (Beverloo's k of about 1.5): roughly 5/2
    n = np.polyfit(np.log(D[fl] - 1.5 * d), np.log(W[fl]), 1)[0]
    print(f"\nexponent of W against (D - 1.5 d): {n:.2f}")
    assert 1.8 < n < 3.3
    # and the Granutools fit with a free Dmin describes the points
    assert r["beverloo_ok"]
    assert 0.0 < r["beverloo_Dmin_mm"] < 3.0 * d
    model = r["beverloo_C"] * math.sqrt(9.81) * ((D[fl] - r["beverloo_Dmin_mm"]) * 1e-3) ** 2.5
    assert np.all(np.abs(model * 1e3 / W[fl] - 1.0) < 0.1)
    assert 0.3 < r["beverloo_c"] < 1.0 and 0.5 < r["beverloo_k"] < 3.0


def test_flow_stops_at_two_diameters(batch):
    r = batch[0]
    assert r["orifice_mm"][0] == pytest.approx(2.0 * r["d_particle_mm"], rel=0.02)
    assert not r["flowing"][0]
    assert r["mass_flow_g_s"][0] == 0.0
    assert r["flow_reason"][0]
    assert r["discharged_g"][0] < 0.1  # a sphere or two at most


def test_cohesion_lowers_flow_rate(batch):
    base, coh = batch
    for D, wb, wc, fb in zip(base["orifice_mm"], base["mass_flow_g_s"], coh["mass_flow_g_s"],
                             base["flowing"]):
        if fb:
            assert wc < 0.9 * wb, f"D {D} mm"
    assert sum(coh["discharged_g"]) < 0.8 * sum(base["discharged_g"])


def test_densities(batch):
    for r in batch:
        rho_b = r["bulk_density_kg_m3"]
        assert 0.45 * 1000 < rho_b < 0.65 * 1000
    base = batch[0]
    for rf, fl in zip(base["flowing_density_kg_m3"], base["flowing"]):
        if fl:
            assert 0.75 * base["bulk_density_kg_m3"] < rf < 1.2 * base["bulk_density_kg_m3"]
        else:
            assert math.isnan(rf)
    assert batch[1]["bulk_density_kg_m3"] < base["bulk_density_kg_m3"]  # cohesion packs looser


def test_cli_json_one_orifice_no_fit(tmp_path, capsys, cli_json, batch):
    rec, wall = cli_json(["twin", "flow", "--preset", "tiny", "--device", "cpu", "--orifice", "24",
                          "--json", "--out", str(tmp_path)], REQUIRED)
    assert rec["orifice_mm"] == [24.0] and rec["flowing"] == [True]
    # fewer than three flowing orifices: no fit, and the record says why
    assert rec["beverloo_ok"] is False and rec["beverloo_C"] is None
    assert "3" in rec["beverloo_reason"]
    # the world gives the same rate alone as in the batch
    assert rec["mass_flow_g_s"][0] == pytest.approx(batch[0]["mass_flow_g_s"][3], rel=1e-9)
    assert (tmp_path / "flow_mass_time.png").stat().st_size > 0
    assert (tmp_path / "flow_beverloo.png").stat().st_size > 0
    with capsys.disabled():
        print(f"\nGranuFlow tiny, D 24 mm alone from the command line: "
              f"{rec['mass_flow_g_s'][0]:.2f} g/s, {rec['wall_s']:.1f} s in the twin, "
              f"{wall:.1f} s with the outputs")


def test_surface_probe_on_the_device_equals_the_host_surface_height():
    """The flow's surface probe (cell tops by atomic maxima on the device, one thread
    per sphere) gives each world's :func:`common.surface_height` of its active spheres
    above the plate, to round-off, and exact counts; a retired world reads as empty, and
    a reading is not changed by the next (on a CPU, Warp's ``numpy()`` is a view: the
    flow's quiet-orifice test once compared each count with itself there)."""
    from demwarp.materials import ContactLaw, Material
    from demwarp.model import ModelBuilder
    from demwarp.simulation import Simulation

    rng = np.random.default_rng(5)
    b = ModelBuilder(gravity=(0, 0, 0))
    worlds = []
    for n in (40, 25, 60):
        x = rng.uniform([-0.03, -0.03, -0.005], [0.03, 0.03, 0.05], (n, 3))
        r = rng.uniform(0.5e-3, 1e-3, n)
        b.add_world(x, r, material=Material(1e7, 0.3, 1500.0), law=ContactLaw(),
                    box=([-0.1, -0.1, -0.1], [0.1, 0.1, 0.1]))
        worlds.append((x, r))
    sim = Simulation(b.finalize(), dt=1e-6)
    probe = common.SurfaceProbe(sim, tube_radius=flow.TUBE_RADIUS, cell=2e-3)
    h, count = probe.read()
    for w, (x, r) in enumerate(worlds):
        above = x[:, 2] > 0
        host = common.surface_height(x[above].astype(np.float32), r[above],
                                     tube_radius=flow.TUBE_RADIUS, cell=2e-3)
        assert h[w] == pytest.approx(host, rel=1e-12, abs=1e-15)
        assert count[w] == len(x)
    sim.retire_worlds([1])
    h2, count2 = probe.read()
    assert count2.tolist() == [40, 0, 60] and h2[1] == 0.0
    assert count.tolist() == [40, 25, 60] and h[1] > 0.0


def test_sliding_plate_opens_the_orifice():
    p = flow.get_preset("tiny").with_(opening="slide", slide_speed=0.25, record_s=0.45)
    rec = flow.run_flow({}, p, 0, orifices=[24.0], device="cpu")
    t = np.array(rec["mass_time"]["time_s"][0])
    m = np.array(rec["mass_time"]["mass_g"][0])
    assert rec["t_opened_s"][0] - rec["t_open_s"][0] == pytest.approx(0.2)
    # the hole (radius 12 mm, centre 50 mm out) reaches the tube wall (23.75 mm) after
    # 14.25 mm of travel: nothing falls before, then the orifice flows
    assert m[t < 0.057].max() == 0.0
    assert rec["flowing"] == [True]
    print(f"\nsliding opening, D 24 mm: {rec['mass_flow_g_s'][0]:.2f} g/s, first mass at "
          f"{t[np.argmax(m > 0)]:.3f} s, window from {rec['steady_window_start_s'][0]:.3f} s")


@pytest.mark.parametrize("params, word", [
    ({"restitution": 0.0}, "restitution"), ({"restitution": 2.0}, "restitution"),
    ({"mu_s": -1.0}, "mu_s"), ({"mu_r": -0.1}, "mu_r"), ({"ced": -10.0}, "ced"),
])
def test_bad_parameters(params, word):
    with pytest.raises(ValueError, match=word):
        flow.run_flow(params, "tiny", device="cpu")


def test_bad_preset_orifice_and_sampling(capsys):
    with pytest.raises(ValueError, match="nope"):
        flow.run_flow({}, "nope", device="cpu")
    for bad in (0.0, -4.0, 60.0, float("nan")):
        with pytest.raises(ValueError, match="orifice"):
            flow.run_flow({}, "tiny", orifices=[bad], device="cpu")
    with pytest.raises(ValueError, match="sample rate"):
        flow.run_flow({}, flow.get_preset("tiny").with_(sample_hz=300.0), orifices=[24.0],
                      device="cpu")
    assert flow.cli(["--preset", "tiny", "--mu-s", "-0.2", "--json"]) == 2
    err = capsys.readouterr()
    assert "mu_s" in err.err and err.out == ""


def test_presets_state_what_they_change():
    paper = flow.get_preset("paper")
    assert paper.orifices_mm == (2.0, 4.0, 8.0, 12.0, 18.0, 22.0, 28.0)
    assert paper.opening == "slide" and paper.slide_speed == 0.05
    assert paper.sample_hz == 100.0 and paper.window_s == 0.5
    assert 120_000 < flow.flow_count(paper) < 140_000  # the reference twin's 130,000
    for name in ("small", "tiny"):
        p = flow.get_preset(name)
        ch = p.changes(paper)
        assert {"sizes", "orifices_mm", "fill_level"} <= set(ch) and p.note
    assert common.to_jsonable(flow.get_preset("tiny").changes(paper))["opening"] == ["slide", "instant"]
