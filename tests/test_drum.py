"""Tests of the GranuDrum twin (twins.drum), on Warp's CPU device with the tiny preset.

One batched simulation (three parameter sets x two drum speeds = six worlds) serves the
physics tests: the dynamic angle rises with the drum speed and with rolling friction, the
cohesive index rises with cohesion, the bed is raised on the left (the image convention of
twins.measure). The rest are fast unit tests of the helpers, the input checks and the CLI.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twins import drum

# one worker runs the module, so its module fixture (the expensive batch) runs once
pytestmark = pytest.mark.xdist_group("drum")

LOW_MUR = {"restitution": 0.5, "mu_s": 0.5, "mu_r": 0.05, "ced": 0.0}
HIGH_MUR = dict(LOW_MUR, mu_r=0.4)
COHESIVE = dict(LOW_MUR, ced=5.0e4)
SPEEDS = (10.0, 50.0)


@pytest.fixture(scope="module")
def batch():
    """Six worlds in one simulation: {name: record}."""
    recs = drum.run_drum_batch([LOW_MUR, HIGH_MUR, COHESIVE], rpm=SPEEDS, preset="tiny", seeds=0,
                            device="cpu")
    for rec in recs:  # shown with pytest -s
        print("\n" + drum.summary(rec))
    return dict(zip(("low_mur", "high_mur", "cohesive"), recs))


def by_rpm(record, key):
    return {r["rpm"]: r[key] for r in record["results"]}


# --------------------------------------------------------------------------- physics


def test_record_structure(batch):
    rec = batch["low_mur"]
    for key in ("twin", "status", "parameters", "preset", "preset_changes", "seed",
                "n_particles", "simulated_s", "wall_s", "device", "units", "fill", "results"):
        assert key in rec
    assert rec["twin"] == "drum" and rec["preset"] == "tiny" and rec["device"] == "cpu"
    assert rec["parameters"] == LOW_MUR
    assert rec["batch_worlds"] == 6
    assert rec["rpm"] == list(SPEEDS)
    assert "sizes" in rec["preset_changes"] and "dt" in rec["preset_changes"]
    assert rec["simulated_s"] == pytest.approx(rec["fill_s"] + rec["spinup_run_s"]
                                               + rec["recording_s"])
    preset = drum.PRESETS["tiny"]
    for res in rec["results"]:
        assert res["images"].shape == (preset.n_images, preset.px, preset.px)
        assert res["images"].dtype == bool
        assert res["n_images"] == preset.n_images
        for key in ("dynamic_angle_deg", "cohesive_index", "cohesive_index_mm", "cubic_a",
                    "cubic_b", "cubic_c", "cubic_d", "cubic_rmse_px"):
            assert math.isfinite(res[key]), key
        assert res["lost_particles"] == 0
        assert res["steady"]
        # the cohesive index is reported in the Granutools 800 px convention and in mm
        assert res["cohesive_index"] == pytest.approx(res["cohesive_index_px"] * 800 / 400)
        assert res["cohesive_index_mm"] == pytest.approx(res["cohesive_index_px"] * 84 / 400)
    # the fill: 50 mL below the level, poured with an excess, settled
    fill = rec["fill"]
    assert fill["at_rest"] and fill["excess_ok"]
    assert fill["n_poured"] > fill["n_particles"] == rec["n_particles"]
    assert 0.35 < fill["packing_fraction"] < 0.65
    json.dumps(drum.json_record(rec))  # plain JSON, images left out


def test_sets_differ_in_particle_count_only_through_their_properties(batch):
    # same seed, same poured gas; the cut count depends on how each set packs
    counts = {k: r["n_particles"] for k, r in batch.items()}
    assert len(set(r["fill"]["n_poured"] for r in batch.values())) == 1
    assert all(300 < c < 600 for c in counts.values())


def test_bed_raised_on_the_left(batch):
    """rpm > 0 turns the drum clockwise in the image (x right, z up): the left wall moves
    up, the bed's centre of mass sits left of the axis and the surface descends to the
    right, as in the real images (twins.measure convention)."""
    for rec in batch.values():
        for res in rec["results"]:
            assert res["bed_centroid_x_mm"] < -5.0
            assert res["bed_angle_deg"] > 20.0
            assert res["dynamic_angle_deg"] > 20.0
            y = res["interface_avg_px"]
            x = res["x_px"]
            assert np.nanmean(y[x < -40]) > np.nanmean(y[x > 40]) + 40
            img = res["images"][0]
            n = img.shape[0]
            assert img[:, : n // 2].sum() > 1.3 * img[:, n // 2:].sum()


def test_angle_rises_with_rpm(batch):
    for name in ("low_mur", "high_mur"):
        a = by_rpm(batch[name], "dynamic_angle_deg")
        assert a[50.0] > a[10.0] + 3.0, (name, a)


def test_angle_rises_with_rolling_friction(batch):
    lo = by_rpm(batch["low_mur"], "dynamic_angle_deg")
    hi = by_rpm(batch["high_mur"], "dynamic_angle_deg")
    assert np.mean(list(hi.values())) > np.mean(list(lo.values())) + 4.0, (lo, hi)
    assert hi[10.0] > lo[10.0] + 4.0, (lo, hi)


def test_cohesive_index_rises_with_ced(batch):
    lo = by_rpm(batch["low_mur"], "cohesive_index")
    hi = by_rpm(batch["cohesive"], "cohesive_index")
    assert hi[10.0] > 1.3 * lo[10.0], (lo, hi)
    assert np.mean(list(hi.values())) > 1.2 * np.mean(list(lo.values())), (lo, hi)
    mm_lo = by_rpm(batch["low_mur"], "cohesive_index_mm")
    mm_hi = by_rpm(batch["cohesive"], "cohesive_index_mm")
    assert mm_hi[10.0] > mm_lo[10.0]


def test_outputs_and_json_cli(batch, tmp_path, monkeypatch, capsys):
    rec = batch["low_mur"]
    paths = drum.write_outputs(rec, tmp_path)
    names = {p.name for p in paths}
    assert {"drum_10rpm.png", "drum_50rpm.png", "drum_10rpm_img00.png",
            "drum_record.json"} <= names
    assert (tmp_path / "drum_10rpm.png").stat().st_size > 1000

    seen = {}

    def fake_run(params, rpm, preset, seed, device=None, **kw):
        seen.update(params=params, rpm=rpm, preset=preset, seed=seed, device=device)
        return rec

    monkeypatch.setattr(drum, "run_drum", fake_run)
    rc = drum.cli(["--preset", "tiny", "--mu-r", "0.05", "--rpm", "10", "50", "--seed", "3",
                "--device", "cpu", "--json", "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert rc == 0
    data = json.loads(out)  # stdout is exactly one JSON object
    assert out.count("\n") == 1
    assert seen["params"]["mu_r"] == 0.05 and seen["rpm"] == [10.0, 50.0]
    assert seen["seed"] == 3 and seen["preset"] == "tiny" and seen["device"] == "cpu"
    for key in ("n_particles", "parameters", "preset", "seed", "simulated_s", "wall_s",
                "device"):
        assert key in data
    for res in data["results"]:
        for key in ("rpm", "dynamic_angle_deg", "cohesive_index", "cubic_a", "cubic_b",
                    "cubic_c", "cubic_d", "cubic_rmse_px"):
            assert key in res
        assert "images" not in res
    assert (tmp_path / "o" / "drum_50rpm.png").is_file()


# --------------------------------------------------------------------------- input checks


@pytest.mark.parametrize("params, word", [
    ({"restitution": 0.0}, "restitution"), ({"restitution": 1.2}, "restitution"),
    ({"mu_s": -0.1}, "mu_s"), ({"mu_r": -0.01}, "mu_r"), ({"ced": -1.0}, "ced"),
    ({"restitution": float("nan")}, "restitution"), ({"friction": 0.3}, "friction"),
])
def test_bad_parameters(params, word):
    with pytest.raises(ValueError, match=word):
        drum.run_drum(params, preset="tiny", device="cpu")


@pytest.mark.parametrize("rpm", [0, -10, [10, 0], [], float("inf")])
def test_bad_rpm(rpm):
    with pytest.raises(ValueError, match="rpm"):
        drum.run_drum(rpm=rpm, preset="tiny", device="cpu")


def test_bad_preset_seed_and_sets():
    with pytest.raises(ValueError, match="sequence"):
        drum.run_drum_batch(LOW_MUR, preset="tiny", device="cpu")
    with pytest.raises(ValueError, match="huge"):
        drum.run_drum(preset="huge", device="cpu")
    with pytest.raises(ValueError, match="seed"):
        drum.run_drum(seed=-1, preset="tiny", device="cpu")


def test_cli_bad_input(capsys):
    assert drum.cli(["--preset", "tiny", "--cor", "1.5", "--json"]) == 2
    err = capsys.readouterr()
    assert "restitution" in err.err and err.out == ""
    assert drum.cli(["--preset", "tiny", "--rpm", "-5"]) == 2
    assert "rpm" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        drum.cli(["--preset", "huge"])


# --------------------------------------------------------------------------- helpers


def test_fill_level_holds_50_ml():
    z = drum.fill_level()
    assert -0.005 < z < 0.0  # 45 % of the drum: just below the axis
    assert drum.segment_area(z) * drum.DRUM_DEPTH_M == pytest.approx(50e-6, rel=1e-9)
    assert drum.segment_area(-1.0) == 0.0
    assert drum.segment_area(1.0) == pytest.approx(math.pi * 0.042**2)
    with pytest.raises(ValueError):
        drum.fill_level(volume=200e-6)


def test_presets():
    paper, small, tiny = (drum.PRESETS[k] for k in ("paper", "small", "tiny"))
    assert paper.dt == 1e-5 and paper.n_images == 50 and paper.image_interval_s == 1.0
    assert paper.sizes.volume_weighted_mean() == pytest.approx(1.1e-3, rel=1e-6)
    for p in (small, tiny):
        assert p.changes(paper)  # each states what it changes
        assert "note" not in p.changes(paper)
        # dt keeps the paper's fraction of the smallest particle's Rayleigh time
        assert p.dt / p.sizes.d_min == pytest.approx(paper.dt / paper.sizes.d_min, rel=1e-6)
    assert drum.get_preset(tiny) is tiny
    long = drum.get_preset("tiny-long")  # tiny with a longer record, nothing else changed
    assert long.changes(tiny) == {"n_images": [6, 24]}
    n_tiny = 0.6 * 50e-6 / tiny.sizes.mean_volume()
    assert 300 < n_tiny < 600
    assert drum.pour_count(tiny.sizes) > n_tiny


def test_loose_gas_inside_and_apart():
    rng = np.random.default_rng(1)
    sizes = drum.PRESETS["tiny"].sizes
    d = sizes.sample(drum.pour_count(sizes), rng)
    x = drum.loose_gas(d, rng)
    r = 0.5 * d
    assert np.all(np.hypot(x[:, 0], x[:, 2]) + r <= 0.042 + 1e-12)
    assert np.all(x[:, 1] - r >= -1e-12) and np.all(x[:, 1] + r <= 0.020 + 1e-12)
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(2 * r.max(), output_type="ndarray")
    gap = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) - r[pairs[:, 0]] - r[pairs[:, 1]]
    assert gap.min() > 0


def test_loose_gas_is_made_once_per_seed_and_leaves_the_generator_as_making_it_would():
    """A batch's samples on one seed share their gas (kept, not made again); a kept gas
    and the generator's state after it are those of making it afresh."""
    sizes = drum.PRESETS["tiny"].sizes
    fresh = np.random.default_rng(7)
    d = sizes.sample(drum.pour_count(sizes), fresh)
    made = drum._relaxed_gas(d, fresh, drum.DRUM_DIAMETER_M, drum.DRUM_DEPTH_M, 0.02, 2000)
    after = fresh.uniform(size=3)
    for _ in range(2):      # the first call may make it, the second is the kept one
        rng = np.random.default_rng(7)
        x = drum.loose_gas(sizes.sample(drum.pour_count(sizes), rng), rng)
        assert np.array_equal(x, made) and np.array_equal(rng.uniform(size=3), after)
    x[0] = 1.0              # a caller's copy: the kept gas is untouched
    rng = np.random.default_rng(7)
    assert np.array_equal(drum.loose_gas(sizes.sample(drum.pour_count(sizes), rng), rng), made)


def test_rotation_sense_and_tilt():
    hull, front, back = drum.drum_walls(30.0)
    # surface velocity of the hull at the left-most point (x = -R): upwards (+z)
    q = np.array([-0.042, 0.01, 0.0])
    v = hull.omega * np.cross(hull.axis, q - hull.origin)
    assert v[2] > 0 and abs(v[0]) < 1e-12
    assert front.rpm == back.rpm == hull.rpm == 30.0
    # the pre-tilt turns the bed the same way: a point at the bottom moves left
    p = drum.tilt_bed(np.array([[0.0, 0.01, -0.03]]), 30.0)[0]
    assert p[0] < 0 and p[2] == pytest.approx(-0.03 * math.cos(math.radians(30)))
    assert drum.bed_angle_deg(np.array([[-1.0, 0, -1.0]]), np.array([1.0])) == pytest.approx(45.0)


def test_block_drift():
    rng = np.random.default_rng(0)
    steady = 40 + rng.normal(0, 1.0, 8)
    assert drum.block_drift_ok(steady, 4, 1.0)
    assert not drum.block_drift_ok(np.linspace(20, 50, 8), 4, 1.0)  # still rising
    # a collapse in the last block with matching means is not steady
    assert not drum.block_drift_ok([60, 64, 66, 70, 75, 76, 43, 66], 4, 1.0)
    assert not drum.block_drift_ok(steady[:7], 4, 1.0)  # too few values
    assert not drum.block_drift_ok(np.r_[steady[:7], np.nan], 4, 1.0)
    assert drum.block_drift_ok(0.01 * (1 + 0.01 * rng.normal(size=8)), 4, 0.05, relative=True)


def test_wall_adhesion_is_measured_not_nan():
    """Powder stuck to the whole drum wall (wall cohesion 4e4 J/m^3) hides the ends of
    the surface in the crop, so the dynamic angle is NaN; the drum still reports what a
    camera sees: the coated ring (wall coverage near 1, against about half without
    adhesion) and the raised bed's centre-of-mass angle."""
    sets = [dict(mu_r=0.1, mu_s=0.5, restitution=0.5, ced=0.0, wall_ced=w) for w in (0.0, 4e4)]
    base, coated = (r["results"][0] for r in
                    drum.run_drum_batch(sets, rpm=(40.0,), preset="tiny", seeds=[0, 0],
                                        device="cpu"))
    assert base["wall_coverage"] < 0.6
    assert coated["wall_coverage"] > 0.8
    assert np.isfinite(coated["bed_angle_deg"])
    assert coated["bed_angle_deg"] > base["bed_angle_deg"] + 5.0
