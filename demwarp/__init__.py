"""demwarp: discrete element method in NVIDIA Warp (engine package).

Materials and contact-law parameters (:mod:`demwarp.materials`), contact sub-models by
family and their registry (:mod:`demwarp.contact`), the static Model of a batch of
worlds with its analytic walls (:mod:`demwarp.model`), the Warp kernels
(:mod:`demwarp.kernels`), State, Control, Solver and Simulation
(:mod:`demwarp.simulation`) and snapshots (:mod:`demwarp.io`).  It knows nothing of
instruments: the validation rigs and the LIGGGHTS reference runner live in
:mod:`twins.validation` and :mod:`twins.liggghts`.
"""

import warp as _wp

_wp.config.log_level = _wp.LOG_WARNING  # keep stdout clean for --json output

__version__ = "0.1.0"
