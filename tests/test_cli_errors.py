"""Bad input through the real command line (subprocesses): exit code, one line naming the
value, no traceback, and no folder left behind."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

CASES = [
    (["demo", "--particles", "0"], 2, "--particles must be >= 1, got 0"),
    (["demo", "--settle", "-1"], 2, "--settle must be > 0 s, got -1.0"),
    (["demo", "--ced", "nan"], 2, "ced must be finite, got nan"),
    (["twin", "heap", "--preset", "tiny", "--device", "cuda:7"], 2,
     "device 'cuda:7' is not available here"),
    (["twin", "heap", "--preset", "tiny", "--mu-s", "-1"], 2, "mu_s must be >= 0, got -1.0"),
    (["twin", "nosuch"], 2,
     "unknown twin 'nosuch'; the twins are heap, flow, drum, funnel, bulk-box, poured-cone, "
     "sandglass, discharge-drop"),
    (["study", "run", "nosuch", "--out", "{out}"], 2, "unknown study 'nosuch'"),
    (["study", "run", "missing.toml", "--out", "{out}"], 2, "study file missing.toml not found"),
    (["study", "run", "quick", "--limit", "0", "--out", "{out}"], 2, "--limit must be >= 1, got 0"),
    (["study", "run", "quick", "--batch-size", "0", "--out", "{out}"], 2,
     "--batch-size must be >= 1, got 0"),
    (["study", "run", "quick", "--preset", "nosuch", "--out", "{out}"], 2,
     "unknown preset 'nosuch'"),
    (["twin", "heap", "--preset", "tiny", "--lift-speed", "-1"], 2,
     "--lift-speed must be > 0 mm/s, got -1"),
    (["twin", "flow", "--preset", "tiny", "--orifice", "-3"], 2,
     "orifice diameter must be in (0, 47.5) mm, got -3 mm"),
    (["twin", "heap", "--preset", "tiny", "--device", "cuda"], 2,
     "device 'cuda' is not available here"),
    (["twin", "heap", "--preset", "tiny", "--wall-mu-s", "0.3", "--wall-friction", "2"], 2,
     "wall_friction 2.0 scales the tied particle-wall friction, but wall_mu_s is given"),
    (["twin", "heap", "--preset", "tiny", "--poisson", "0.6"], 2,
     "poisson must be in [0, 0.499], got 0.6"),
    (["twin", "heap", "--mu-r", "-2"], 2, "mu_r must be >= 0, got -2.0"),
    (["twin", "bulk-box", "--preset", "tiny", "--target-bulk-density", "-5"], 2,
     "--target-bulk-density must be > 0 kg/m^3, got -5"),
    (["twin", "sandglass", "--preset", "tiny", "--mu-r", "-0.1"], 2, "mu_r must be >= 0, got -0.1"),
    (["twin", "discharge-drop", "--preset", "tiny", "--wall-restitution", "1.5"], 2,
     "wall_restitution must be in"),
    (["twin", "discharge-drop", "--rig-material", "wood"], 2,
     "argument --rig-material: invalid choice: 'wood'"),
    (["study", "run"], 2, "the following arguments are required: name"),
    (["calibrate", "{measured}", "--device", "cuda", "--out", "{out}"], 1,
     "device 'cuda' is not available here"),
    (["validate", "--device", "cuda"], 2, "device 'cuda' is not available here"),
    (["study", "report", "{out}"], 1, "results.nc not found"),
    (["study", "compare", "{out}", "{out}"], 1, "sensitivity.nc not found"),
]


@pytest.mark.parametrize("argv,code,message", CASES, ids=[" ".join(c[0][:3]) for c in CASES])
def test_bad_input_is_one_line(tmp_path, argv, code, message):
    out = tmp_path / "run"
    measured = Path(__file__).resolve().parents[1] / "examples" / "hidden-bridging" / "measured.csv"
    argv = [a.replace("{out}", str(out)).replace("{measured}", str(measured)) for a in argv]
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cache"))
    p = subprocess.run([sys.executable, "-m", "studies.cli", *argv], capture_output=True,
                       text=True, cwd=tmp_path, env=env, timeout=300)
    lines = p.stderr.splitlines()      # Warp's "no CUDA driver" note included: none
    assert p.returncode == code, p.stderr
    assert len(lines) == 1 and message in lines[0], p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert not out.exists()


def test_version_and_twin_help():
    for argv, text in ((["--version"], "demwarp 0.1.0"),
                       (["twin", "--help"], "heap, flow, drum, funnel, bulk-box, poured-cone, "
                                            "sandglass, discharge-drop")):
        p = subprocess.run([sys.executable, "-m", "studies.cli", *argv], capture_output=True,
                           text=True, timeout=120)
        assert p.returncode == 0 and text in p.stdout


def _cli(argv, tmp_path, **kw):
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cache"))
    return subprocess.run([sys.executable, "-m", "studies.cli", *argv], capture_output=True,
                          text=True, cwd=tmp_path, env=env, **kw)


def test_debug_shows_the_traceback(tmp_path):
    p = _cli(["--debug", "twin", "heap", "--preset", "tiny", "--mu-s", "-1"], tmp_path,
             timeout=300)
    assert p.returncode != 0
    assert "Traceback" in p.stderr and "mu_s must be >= 0, got -1.0" in p.stderr


def test_a_twin_without_a_preset_says_what_runs_on_a_cpu(tmp_path):
    p = _cli(["twin", "heap", "--lift-speed", "-1"], tmp_path, timeout=300)
    lines = p.stderr.splitlines()
    assert p.returncode == 2 and len(lines) == 2, p.stderr
    assert "no --preset given: running 'small' on the CPU ('paper' is for a GPU)" in lines[0]
    assert "--lift-speed must be > 0 mm/s, got -1" in lines[1]


def test_default_run_folder_of_a_study_file():
    from studies.cli import default_run_folder

    assert default_run_folder("quick") == Path("runs/quick")
    assert default_run_folder("some/x.toml") == Path("runs/x")
    assert default_run_folder("/abs/where/x.toml") == Path("runs/x")


def test_ctrl_c_under_dask_workers_is_one_line_and_resumable(tmp_path):
    """SIGINT to ``study run --workers 1`` while a batch runs: one line saying what was
    kept and how to resume (the workers ignore the interrupt), exit 130, results.nc
    with every sample and its status."""
    import signal
    import time

    import xarray as xr

    out = tmp_path / "run"
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cache"))
    proc = subprocess.Popen([sys.executable, "-m", "studies.cli", "study", "run", "quick",
                             "--workers", "1", "--batch-size", "1", "--limit", "40",
                             "--out", str(out)], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # a test worker may ignore SIGINT, and the child would inherit it
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 400
    while time.time() < deadline and not list((out / "batches").glob("*.nc")):
        time.sleep(1)
    assert list((out / "batches").glob("*.nc")), "no batch finished in time"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    lines = [ln for ln in stderr.replace("\r", "\n").splitlines()
             if ln.strip() and not ln.startswith("study:")]    # the progress bar's frames
    assert proc.returncode == 130, stderr[-3000:]
    assert len(lines) == 1, stderr[-3000:]
    assert lines[0].startswith("demwarp: interrupted; ") and "the same command again resumes" \
        in lines[0]
    with xr.open_dataset(out / "results.nc") as ds:
        status = list(ds["status"].values.astype(str))
    assert len(status) == 320 and status.count("ok") >= 1
