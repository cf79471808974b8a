"""Test set-up: Warp on the CPU, with a kernel cache of each test process's own."""

import json
import os
import tempfile
import time
from pathlib import Path

import pytest
import warp as wp

_worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
_cache = Path(os.environ.get("DEMWARP_TEST_CACHE", tempfile.gettempdir())) / f"demwarp-warp-cache-{_worker}"
# read by Warp when it starts, here and in the command lines the tests start
os.environ["WARP_CACHE_PATH"] = str(_cache)
wp.config.log_level = wp.LOG_WARNING

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture
def cli_json(capsys):
    """Run ``demwarp ARGV`` in-process; check it succeeded and printed exactly one JSON
    object holding the ``required`` keys; return (record, wall seconds)."""
    from studies.cli import main

    def run(argv, required=()):
        t0 = time.perf_counter()
        rc = main(list(argv))
        wall = time.perf_counter() - t0
        out = capsys.readouterr().out
        assert rc == 0
        assert out.count("\n") == 1  # stdout is only the JSON object
        rec = json.loads(out)
        for key in required:
            assert key in rec
        return rec, wall

    return run
