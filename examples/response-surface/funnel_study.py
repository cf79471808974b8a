"""``demwarp study ARGS`` for the funnel chain, with one twin bug worked around.

``twins.measure.gaussian_profile_angle`` raises (scipy's curve_fit: "Optimal parameters
not found ... maxfev = 20000") when a heap is too flat for a Gaussian: at `tiny`, with
Xie 2021's low friction, the heap spreads over the tray to two or three particles high.
The exception aborts the whole batch; the study runner then reruns every sample of it
alone (twice the cost) and records each failing one as "failed", losing its flank-line
angle too.  Here a failed fit gives a NaN Gaussian angle instead, so the record keeps its
other measures and the ANOVA leaves the NaN out.  Everything else is `demwarp study`.

    python examples/response-surface/funnel_study.py run FILE.toml --out DIR ...
"""

import math
import sys

from twins import measure

_fit = measure.gaussian_profile_angle


def _fit_or_nan(u, height):
    try:
        return _fit(u, height)
    except RuntimeError:
        return {"angle_deg": math.nan}


measure.gaussian_profile_angle = _fit_or_nan

if __name__ == "__main__":
    from studies.cli import main

    sys.exit(main(["study", *sys.argv[1:]]))
