"""demwarp: discrete element method in NVIDIA Warp (engine package).

Materials and contact laws (:mod:`demwarp.materials`), the static model of a batch of
worlds with its analytic walls (:mod:`demwarp.model`), the Warp kernels
(:mod:`demwarp.kernels`), the state and simulation loop (:mod:`demwarp.simulation`),
snapshots (:mod:`demwarp.io`), validation (:mod:`demwarp.validate`) and the LIGGGHTS
reference runner (:mod:`demwarp.liggghts`).
"""

import warp as _wp

_wp.config.log_level = _wp.LOG_WARNING  # keep stdout clean for --json output

__version__ = "0.1.0"
