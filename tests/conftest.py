"""Test set-up: Warp on the CPU, with a kernel cache of each test process's own."""

import os
import tempfile
from pathlib import Path

import warp as wp

_worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
_cache = Path(os.environ.get("DEMWARP_TEST_CACHE", tempfile.gettempdir())) / f"demwarp-warp-cache-{_worker}"
wp.config.kernel_cache_dir = str(_cache)
wp.config.log_level = wp.LOG_WARNING

SHARED = Path(__file__).resolve().parents[2] / "shared"
