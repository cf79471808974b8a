"""Bad input through the real command line (subprocesses): exit code, one line naming the
value, no traceback, and no folder left behind."""

import os
import subprocess
import sys

import pytest

CASES = [
    (["demo", "--particles", "0"], 2, "--particles must be >= 1, got 0"),
    (["demo", "--settle", "-1"], 2, "--settle must be > 0 s, got -1.0"),
    (["demo", "--ced", "nan"], 2, "ced must be finite, got nan"),
    (["twin", "heap", "--preset", "tiny", "--device", "cuda:7"], 2,
     "device 'cuda:7' is not available here"),
    (["twin", "heap", "--preset", "tiny", "--mu-s", "-1"], 2, "mu_s must be >= 0, got -1.0"),
    (["twin", "nosuch"], 2, "unknown twin 'nosuch'; the twins are heap, flow, drum"),
    (["study", "run", "nosuch", "--out", "{out}"], 2, "unknown study 'nosuch'"),
    (["study", "run", "missing.toml", "--out", "{out}"], 2, "study file missing.toml not found"),
    (["study", "run", "quick", "--limit", "0", "--out", "{out}"], 2, "--limit must be >= 1, got 0"),
    (["study", "run", "quick", "--batch-size", "0", "--out", "{out}"], 2,
     "--batch-size must be >= 1, got 0"),
    (["study", "run", "quick", "--preset", "nosuch", "--out", "{out}"], 2,
     "unknown preset 'nosuch'"),
    (["study", "report", "{out}"], 1, "results.nc not found"),
    (["study", "compare", "{out}", "{out}"], 1, "sensitivity.nc not found"),
]


@pytest.mark.parametrize("argv,code,message", CASES, ids=[" ".join(c[0][:3]) for c in CASES])
def test_bad_input_is_one_line(tmp_path, argv, code, message):
    out = tmp_path / "run"
    argv = [a.replace("{out}", str(out)) for a in argv]
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cache"))
    p = subprocess.run([sys.executable, "-m", "studies.cli", *argv], capture_output=True,
                       text=True, cwd=tmp_path, env=env, timeout=300)
    lines = [ln for ln in p.stderr.splitlines() if not ln.startswith("Warp CUDA")]
    assert p.returncode == code, p.stderr
    assert len(lines) == 1 and message in lines[0], p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert not out.exists()


def test_version_and_twin_help():
    for argv, text in ((["--version"], "demwarp 0.1.0"), (["twin", "--help"], "heap, flow, drum")):
        p = subprocess.run([sys.executable, "-m", "studies.cli", *argv], capture_output=True,
                           text=True, timeout=120)
        assert p.returncode == 0 and text in p.stdout
