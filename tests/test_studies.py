"""Study machinery: runs that lose nothing, failed samples, Dask, datasets, analysis and
reports (on a fast stand-in twin), and one real GranuHeap study at the tiny preset."""

import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

sys.path.insert(0, str(Path(__file__).parent))

import fake_twin  # noqa: E402
import twins  # noqa: E402
from studies import designs, runner  # noqa: E402
from studies.analysis import analyze_run  # noqa: E402
from studies.report import indices_against, write_report  # noqa: E402


@pytest.fixture
def fake(monkeypatch, tmp_path):
    monkeypatch.setitem(twins.TWINS, "drum", fake_twin.TWIN)
    log = tmp_path / "calls.log"
    monkeypatch.setattr(fake_twin, "LOG", str(log))
    monkeypatch.setattr(fake_twin, "INTERRUPT_AFTER", None)
    monkeypatch.setattr(fake_twin, "FAIL_MU_S", -1.0)
    fake_twin._batches[0] = 0
    return log


def spec(n=40, kind="sobol"):
    base = designs.jenkins2024("drum", "tiny")
    base = designs.StudySpec.from_dict({**base.to_dict(), "conditions": {"rpm": [10.0, 30.0]}})
    return designs.space_filling_companion(base, kind, n=n)


def test_run_writes_a_plain_netcdf_dataset(fake, tmp_path):
    path = runner.run_study(spec(), tmp_path / "run", batch_size=16, progress=False)
    ds = xr.open_dataset(path)
    assert ds.sizes["sample"] == 40 and ds.sizes["rpm"] == 2
    assert ds["angle_deg"].attrs["units"] == "deg"
    assert ds["angle_by_rpm_deg"].dims == ("sample", "rpm")
    assert set(ds["status"].values.astype(str)) == {"ok"}
    for key in ("demwarp_version", "git_commit", "preset", "device", "warp_version", "seeds",
                "date", "wall_time_s", "Conventions", "title", "history", "source",
                "preset_changes"):
        assert key in ds.attrs
    # CF: a convention named, seeds as an array, English long names, every dimension a
    # coordinate
    assert ds.attrs["Conventions"].startswith("CF-")
    assert list(np.atleast_1d(ds.attrs["seeds"])) == [0]
    assert ds["angle_deg"].attrs["long_name"] == "angle"
    assert all(d in ds.coords for d in ds.dims)
    expected = (20 + 30 * ds["mu_r"] + 1e-4 * ds["ced"] + 2 * np.sin(ds["mu_s"])
                + 0.01 * (-1.0) ** ds["seed"])
    assert np.allclose(ds["angle_deg"], expected)


def test_resume_after_a_kill_loses_and_repeats_nothing(fake, tmp_path, monkeypatch):
    out = tmp_path / "run"
    monkeypatch.setattr(fake_twin, "INTERRUPT_AFTER", 2)
    with pytest.raises(KeyboardInterrupt, match="16 of 40 samples are kept .* the same "
                                                "command again resumes"):
        runner.run_study(spec(), out, batch_size=8, progress=False)
    assert len(list((out / "batches").glob("*.nc"))) == 2
    with xr.open_dataset(out / "results.nc") as partial:   # what the interrupt kept
        status = list(partial["status"].values.astype(str))
    assert status.count("ok") == 16 and status.count("not run") == 24
    (out / "batches" / "b00002.nc.tmp999").write_bytes(b"half a file")  # killed mid-write
    monkeypatch.setattr(fake_twin, "INTERRUPT_AFTER", None)
    path = runner.run_study(spec(), out, batch_size=8, progress=False)
    calls = fake.read_text().splitlines()
    assert len(calls) == 40 and len(set(calls)) == 40  # every sample exactly once
    again = runner.run_study(spec(), out, batch_size=8, progress=False)  # all done: no work
    assert len(fake.read_text().splitlines()) == 40
    ref = runner.run_study(spec(), tmp_path / "ref", batch_size=8, progress=False)
    a, b = xr.open_dataset(path), xr.open_dataset(ref)
    assert again == path
    xr.testing.assert_identical(a.drop_attrs(), b.drop_attrs())


def test_a_copied_run_folder_resumes_on_another_machine(fake, tmp_path):
    """A partial run folder copied elsewhere (another machine's disk) resumes there and
    recomputes nothing that the copy holds: the folder names no absolute path."""
    import shutil

    first = tmp_path / "here" / "run"
    runner.run_study(spec(), first, batch_size=8, limit=16, progress=False)
    assert len(fake.read_text().splitlines()) == 16
    copy = tmp_path / "there" / "run"
    shutil.copytree(first, copy)
    shutil.rmtree(tmp_path / "here")
    path = runner.run_study(spec(), copy, batch_size=8, progress=False)
    calls = fake.read_text().splitlines()
    assert len(calls) == 40 and len(set(calls)) == 40
    with xr.open_dataset(path) as ds:
        assert set(ds["status"].values.astype(str)) == {"ok"}


def test_resume_with_another_batch_size_or_limit_computes_only_what_is_missing(fake, tmp_path):
    out = tmp_path / "run"
    first = xr.open_dataset(runner.run_study(spec(), out, batch_size=4, limit=10, progress=False))
    # every sample of the design is in results.nc, those beyond the limit as "not run"
    assert first.sizes["sample"] == 40 and first.attrs["n_not_run"] == 30
    status = first["status"].values.astype(str)
    assert set(status[:10]) == {"ok"} and set(status[10:]) == {"not run"}
    assert np.isnan(first["angle_deg"].values[10:]).all()
    X, names = spec().sample()
    np.testing.assert_allclose(first["mu_r"].values, X[:, names.index("mu_r")])
    assert first["ced"].attrs["units"] == "J m-3"
    path = runner.run_study(spec(), out, batch_size=16, progress=False)
    calls = fake.read_text().splitlines()
    assert len(calls) == 40 and len(set(calls)) == 40       # the first 10 were kept
    ref = runner.run_study(spec(), tmp_path / "ref", batch_size=8, progress=False)
    a, b = xr.open_dataset(path), xr.open_dataset(ref)
    xr.testing.assert_identical(a.drop_attrs(), b.drop_attrs())


def test_resume_into_a_folder_of_another_study_is_refused(fake, tmp_path):
    out = tmp_path / "run"
    runner.run_study(spec(n=8), out, batch_size=4, progress=False)
    before = sorted(p.name for p in (out / "batches").iterdir())
    with pytest.raises(ValueError, match=r"holds another study: preset 'tiny' \(this run: 'paper'\)"):
        runner.run_study(spec(n=8), out, preset="paper", progress=False)
    with pytest.raises(ValueError, match="holds another study.*n_samples 8 .this run: 16."):
        runner.run_study(spec(n=16), out, progress=False)
    assert sorted(p.name for p in (out / "batches").iterdir()) == before
    assert len(fake.read_text().splitlines()) == 8


def test_a_design_computed_elsewhere_resumes_whatever_its_last_bits(fake, tmp_path,
                                                                   monkeypatch):
    """A study folder copied from another machine, whose libraries gave the design's
    values in other last bits, resumes; so does one whose manifest holds the exact-bytes
    fingerprint of older manifests.  A design that really differs is still refused."""
    import json

    out = tmp_path / "run"
    runner.run_study(spec(n=8), out, batch_size=4, limit=4, progress=False)
    table = runner.sample_table

    def shifted(*a, **k):          # the same design, computed with other last bits
        X, names, seeds = table(*a, **k)
        return X * (1.0 + 4e-16), names, seeds

    monkeypatch.setattr(runner, "sample_table", shifted)
    runner.run_study(spec(n=8), out, batch_size=4, limit=6, progress=False)
    manifest = out / runner.MANIFEST
    old = json.loads(manifest.read_text())
    X, names, seeds = shifted(spec(n=8))
    old["design_hash"] = runner._design_hash(X, names, seeds, digits=None)
    manifest.write_text(json.dumps(old))
    runner.run_study(spec(n=8), out, batch_size=4, progress=False)
    assert len(fake.read_text().splitlines()) == 8          # nothing computed twice
    monkeypatch.setattr(runner, "sample_table", lambda *a, **k: (
        table(*a, **k)[0] * 1.001, *table(*a, **k)[1:]))
    with pytest.raises(ValueError, match="holds another study: design_hash"):
        runner.run_study(spec(n=8), out, progress=False)


def test_a_study_its_twin_cannot_run_is_refused_before_anything_runs(fake, tmp_path):
    base = spec(n=8).to_dict()
    bad = {
        "unknown preset 'nosuch'": dict(base, preset="nosuch"),
        r"mu_s must be >= 0, got -1": dict(base, parameters=[
            dict(p, bounds=[-1.0, 0.5]) if p["name"] == "mu_s" else p
            for p in base["parameters"]]),
        "'stiffness' is not one the drum twin takes": dict(base, parameters=[
            *base["parameters"], {"name": "stiffness", "units": "Pa", "bounds": [1, 2]}]),
        r"units 'J/m\^3', but the drum twin takes it in 'J m-3'": dict(base, parameters=[
            dict(p, units="J/m^3") if p["name"] == "ced" else p for p in base["parameters"]]),
    }
    for message, d in bad.items():
        with pytest.raises(ValueError, match=message):
            runner.run_study(designs.StudySpec.from_dict(d), tmp_path / "run", progress=False)
        assert not (tmp_path / "run").exists()
    for kw, message in (({"batch_size": 0}, "--batch-size must be >= 1"),
                        ({"limit": 0}, "--limit must be >= 1")):
        with pytest.raises(ValueError, match=message):
            runner.run_study(spec(n=8), tmp_path / "run", progress=False, **kw)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        runner.run_study(spec(n=8), tmp_path / "file", progress=False)
    assert not fake.exists()                                  # nothing ran


def test_study_run_errors_are_one_line(fake, tmp_path, capsys):
    from studies.cli import main

    f = tmp_path / "s.toml"
    f.write_text(spec(n=8).to_toml().replace('preset = "tiny"', 'preset = "nosuch"'))
    assert main(["study", "run", str(f), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "unknown preset 'nosuch'" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_response_surface_study_anova_and_optimise(fake, tmp_path, capsys):
    import json

    from studies.cli import main

    d = {"name": "bbd", "twin": "drum", "preset": "tiny", "seeds": [0, 1],
         "design": {"kind": "box_behnken", "center": 3, "seed": 5},
         "conditions": {"rpm": [10.0, 30.0]},
         "parameters": [{"name": "mu_r", "bounds": [0.05, 0.3]},
                        {"name": "mu_s", "bounds": [0.2, 0.8]},
                        {"name": "ced", "bounds": [0.0, 2e4]}]}
    s = designs.StudySpec.from_dict(d)
    assert s.n_samples == 15 and "center = 3" in s.to_toml()
    path = runner.run_study(s, tmp_path / "run", batch_size=8, progress=False)
    assert xr.open_dataset(path).sizes["sample"] == 30
    assert main(["study", "anova", str(tmp_path / "run"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["responses"]
    # the fake twin's angle: 20 + 30 mu_r + 1e-4 ced + 2 sin(mu_s) + 0.01 (-1)^seed
    fit = out["angle_deg"]
    assert fit["actual_coefficients"]["mu_r"] == pytest.approx(30.0, rel=1e-6)
    assert fit["actual_coefficients"]["ced"] == pytest.approx(1e-4, rel=1e-6)
    assert fit["r2"] > 0.999 and "angle_by_rpm_deg@rpm=30" in out
    assert main(["study", "optimise", str(tmp_path / "run"), "--target", "angle_deg=30",
                 "--confirm", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    best = res["solutions"][0]
    assert best["relative_error_percent"]["angle_deg"] < 0.01
    conf = res["confirmation"]["measures"]["angle_deg"]
    assert conf["relative_error_percent"] < 0.1 and len(conf["values"]) == 2
    assert main(["study", "optimise", str(tmp_path / "run"), "--target", "angle_deg"]) == 2
    assert "MEASURE=VALUE" in capsys.readouterr().err
    bad = dict(d, parameters=[{"name": "restitution", "bounds": [0.5, 0.95]},
                              {"name": "mu_s", "bounds": [0.2, 0.8]}],
               design={"kind": "central_composite", "center": [2, 2]})
    with pytest.raises(ValueError, match=r"outside the allowed range: restitution must be in"):
        runner.run_study(designs.StudySpec.from_dict(bad), tmp_path / "ccd", progress=False)


def test_failed_sample_is_recorded_and_the_study_goes_on(fake, tmp_path, monkeypatch):
    s = spec(n=16)
    X, names = s.sample()
    monkeypatch.setattr(fake_twin, "FAIL_MU_S", float(X[3, names.index("mu_s")]))
    ds = xr.open_dataset(runner.run_study(s, tmp_path / "run", batch_size=8, progress=False))
    status = ds["status"].values.astype(str)
    assert status[3] == "failed" and (status != "failed").sum() == 15
    assert "world 0, step 12, particle 3" in str(ds["message"].values[3])
    assert np.isnan(ds["angle_deg"].values[3]) and np.isfinite(ds["angle_deg"].values[4])


def test_dask_local_cluster_gives_the_same_dataset(fake, tmp_path):
    from dask.distributed import Client, LocalCluster

    local = xr.open_dataset(runner.run_study(spec(), tmp_path / "a", batch_size=8,
                                             progress=False))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        dist = xr.open_dataset(runner.run_study(spec(), tmp_path / "b", batch_size=8,
                                                scheduler=client, progress=False))
    xr.testing.assert_identical(local.drop_attrs(), dist.drop_attrs())


def test_one_worker_per_gpu_names_its_device():
    """The multi-GPU code path on CPU workers: in a cluster of 2 workers named 0 and 1,
    the per-worker device resolves to cuda:0 on one and cuda:1 on the other, and batches
    go to whichever worker is free (no GPU idles: both workers get work)."""
    import time as _time

    from dask.distributed import Client, LocalCluster

    def where(_):
        _time.sleep(0.2)
        return runner.worker_device(runner.PER_WORKER_GPU)

    assert runner.worker_device(runner.PER_WORKER_GPU) == "cuda:0"  # outside a worker
    assert runner.worker_device("cpu") == "cpu"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        got = client.gather(client.map(where, range(8), pure=False))
    assert set(got) == {"cuda:0", "cuda:1"}
    with pytest.raises(ValueError, match="at least one GPU"):
        runner.local_gpu_cluster(0)


def test_slurm_cluster_asks_one_gpu_per_job():
    """The SLURM path (dask-jobqueue) builds a job of one single-threaded worker with one
    GPU and the user's extra directives; nothing is submitted (no SLURM here)."""
    pytest.importorskip("dask_jobqueue")
    from studies.runner import slurm_gpu_cluster

    with pytest.raises(ValueError, match="at least one SLURM job"):
        slurm_gpu_cluster(0)
    cluster = slurm_gpu_cluster(2, directives=["--partition=gpu"], walltime="01:30:00",
                                scale=False)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    for line in ("#SBATCH --gres=gpu:1", "#SBATCH --partition=gpu", "#SBATCH -t 01:30:00",
                 "--nthreads 1"):
        assert line in script, script


def test_analyze_and_report(fake, tmp_path):
    small = tmp_path / "small"
    runner.run_study(spec(n=40), small, batch_size=40, progress=False)
    with pytest.raises(ValueError, match="needs at least 300"):
        analyze_run(small)
    run = tmp_path / "run"
    runner.run_study(spec(n=320), run, batch_size=160, progress=False)
    sens = xr.open_dataset(analyze_run(run))
    assert set(sens.dims) >= {"measure", "term"}
    for v in ("S", "Sa", "Sb", "ST", "S_conf"):
        assert v in sens
    s = sens["S"].sel(measure="angle_deg").isel(rpm=0)  # a measure without rpm repeats
    # the stand-in is additive: S_i = Var(f_i) / sum Var(f_j), with uniform inputs
    u = np.linspace(0.15, 1.0, 100001)
    var = {"mu_r": (30 * 0.69) ** 2 / 12, "ced": 7.0**2 / 12, "mu_s": np.var(2 * np.sin(u)),
           "restitution": 0.0}
    total = sum(var.values())
    for term, v in var.items():
        assert float(s.sel(term=term)) == pytest.approx(v / total, abs=0.03), term
    report = write_report(run)
    text = report.read_text()
    assert "First-order sensitivity indices" in text and "angle_deg" in text
    assert (run / "figures" / "first_order_indices.png").stat().st_size > 1000
    # the indices against the speed; none with a single speed
    assert "figures/indices_against_rpm.png" in text
    assert (run / "figures" / "indices_against_rpm.png").stat().st_size > 1000
    assert indices_against(sens.sel(rpm=[10.0]), "rpm", tmp_path / "one.png") is None


def test_bad_study_input(tmp_path):
    with pytest.raises(ValueError, match="twin"):
        twins.get_twin("nope")
    with pytest.raises(ValueError, match="limit"):
        runner.sample_table(spec(), limit=0)


def test_grid_against_space_filling_is_reported(fake, tmp_path, capsys):
    from studies.cli import main

    base = designs.jenkins2024("drum", "tiny")
    base = designs.StudySpec.from_dict({**base.to_dict(), "conditions": {"rpm": [10.0]}})
    grid, space = tmp_path / "grid", tmp_path / "space"
    runner.run_study(base, grid, batch_size=400, progress=False)
    runner.run_study(designs.space_filling_companion(base, "sobol"), space, batch_size=400,
                     progress=False)
    assert xr.open_dataset(grid / "results.nc").sizes["sample"] == 756
    for d in (grid, space):
        analyze_run(d)
    assert main(["study", "compare", str(grid), str(space)]) == 0
    text = (grid / "design_comparison.md").read_text()
    assert "mu_r" in text and "angle_deg" in text


def test_screen_path_and_held_parameters(fake, tmp_path, capsys):
    """The Xie 2021 chain on the stand-in twin: a Plackett-Burman screen (its main
    effects, Pareto chart), the steepest-ascent path of its first-order fit written as a
    study file, and a Box-Behnken study with a held parameter (lo == hi)."""
    import json

    from studies.cli import main

    pb = {"name": "pb", "twin": "drum", "preset": "tiny", "seeds": [0, 1],
          "design": {"kind": "plackett_burman", "dummies": 4, "seed": 1},
          "parameters": [{"name": "mu_r", "bounds": [0.05, 0.3]},
                         {"name": "mu_s", "bounds": [0.2, 0.8]},
                         {"name": "ced", "bounds": [0.0, 2e4]},
                         {"name": "restitution", "bounds": [0.3, 0.7]}]}
    runner.run_study(designs.StudySpec.from_dict(pb), tmp_path / "pb", batch_size=8,
                     progress=False)
    assert main(["study", "anova", str(tmp_path / "pb"), "--response", "angle_deg", "--json",
                 "--out", str(tmp_path / "pb" / "anova")]) == 0
    effects = json.loads(capsys.readouterr().out)["screening"]["angle_deg"]
    # angle = 20 + 30 mu_r + 1e-4 ced + 2 sin(mu_s): effects 30 x 0.25, 1e-4 x 2e4, ...
    assert effects["mu_r"]["effect"] == pytest.approx(7.5, rel=1e-6)
    assert effects["ced"]["effect"] == pytest.approx(2.0, rel=1e-6)
    assert abs(effects["restitution"]["effect"]) < 1e-9
    assert effects["mu_r"]["p"] < 0.05 and effects["restitution"]["p"] > 0.05
    assert (tmp_path / "pb" / "anova" / "figures" / "angle_deg_pareto.png").exists()
    path_toml = tmp_path / "path.toml"
    assert main(["study", "path", str(tmp_path / "pb"), "--response", "angle_deg",
                 "--step-factor", "mu_r", "--step", "0.5", "--steps", "4",
                 "--out", str(path_toml)]) == 0
    capsys.readouterr()
    path = designs.StudySpec.from_toml(path_toml)
    X, names = path.sample()
    assert path.design == "steepest_ascent" and len(X) == 4
    steps = np.diff(X, axis=0)
    # each factor moves in proportion to its coded coefficient: mu_r 0.5 coded per step
    assert steps[:, names.index("mu_r")] == pytest.approx(0.5 * 0.125)
    # coded coefficients: mu_r 30 x 0.125 = 3.75, ced 1e-4 x 1e4 = 1; ced's half-range 1e4
    assert steps[:, names.index("ced")] == pytest.approx(0.5 * (1.0 / 3.75) * 1e4, rel=1e-6)
    assert np.allclose(steps[:, names.index("restitution")], 0.0, atol=1e-12)   # no effect
    bbd = {"name": "bbd-held", "twin": "drum", "preset": "tiny", "seeds": [0],
           "design": {"kind": "box_behnken", "center": 3, "seed": 1},
           "parameters": [{"name": "mu_r", "bounds": [0.05, 0.3]},
                          {"name": "mu_s", "bounds": [0.2, 0.8]},
                          {"name": "ced", "bounds": [0.0, 2e4]},
                          {"name": "restitution", "bounds": [0.4, 0.4]}]}
    spec = designs.StudySpec.from_dict(bbd)
    X, names = spec.sample()
    assert len(X) == 15 and np.all(X[:, names.index("restitution")] == 0.4)
    runner.run_study(spec, tmp_path / "bbd", batch_size=8, progress=False)
    assert main(["study", "anova", str(tmp_path / "bbd"), "--response", "angle_deg",
                 "--out", str(tmp_path / "bbd" / "anova")]) == 0
    figures = {p.name for p in (tmp_path / "bbd" / "anova" / "figures").glob("*.png")}
    assert {"angle_deg_effects.png", "angle_deg_interaction.png",
            "angle_deg_surface.png", "angle_deg_diagnostics.png"} <= figures


def test_recurring_design_points_take_seeds_of_their_own():
    """Centre points replicate the procedure: each recurrence runs with new seeds, so
    the pure error of a response-surface fit is a real spread, not zero."""
    root = Path(__file__).resolve().parents[1]
    spec = designs.StudySpec.from_toml(root / "examples" / "response-surface"
                                       / "sandglass-ccd.toml")
    spec = designs.StudySpec.from_dict({**spec.to_dict(), "seeds": [0, 1]})
    X, names, seeds = runner.sample_table(spec)
    assert len(X) == 40
    pairs = {(tuple(np.round(x, 9)), s) for x, s in zip(X, seeds)}
    assert len(pairs) == 40                                     # no run twice
    centre = np.all(np.isclose(X, [0.3, 0.15, 0.4]), axis=1)
    assert sorted(seeds[centre]) == list(range(12))              # 6 centres x 2 seeds
    # a design without recurring points keeps its seeds
    grid = designs.jenkins2024("heap", "tiny")
    assert set(runner.sample_table(grid)[2]) == set(grid.seeds)


def test_memory_batch_size_fills_the_card():
    from studies.runner import memory_batch_size

    # 16 samples peaked at 1 GB: 80 GB at 60 % holds 768 such samples
    assert memory_batch_size(16, 10**9, 80 * 10**9) == 768
    assert memory_batch_size(16, 10**9, 80 * 10**9, fraction=0.3) == 384
    # bounded below by the probe and above by ``hi``
    assert memory_batch_size(16, 40 * 10**9, 80 * 10**9) == 19
    assert memory_batch_size(16, 70 * 10**9, 80 * 10**9) == 16
    assert memory_batch_size(16, 10**6, 80 * 10**9) == 1024  # short enough to resume
    with pytest.raises(ValueError, match="positive"):
        memory_batch_size(16, 0, 80 * 10**9)
