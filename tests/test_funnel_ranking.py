"""Issue 17's sanity physics check of the funnel twin: the angle of repose rises with
rolling friction mu_r, sliding friction mu_s and JKR surface energy gamma, which Xie 2021's
screening ranked mu_r > mu_s > gamma.  At `tiny` on the CPU the first two rise, gamma only
weakly, and the ranking comes out mu_s > mu_r > gamma; Xie's order is kept here as a
strict xfail with the reason.

Design: Xie 2021's Box-Behnken ranges (E mu_r 0-0.1, D mu_s 0.2-0.52, I gamma 0-0.016 J
m-2), each factor at its low and high level with the others at the centre (0.05, 0.36,
0.008), the factors Xie found insignificant at the medians of their Table 2 (restitution
0.55, particle-steel restitution 0.6, sliding 0.45, rolling 0.125; Poisson's ratio and
shear modulus the preset's), 2 seeds per level: 12 worlds in one batch.

Measured first (seeds 0 and 1, 2026-12-16; effect = mean(high) - mean(low), pooled
seed-to-seed sd over the 6 cells, 6 df; SE of an effect = sd at 2 seeds a level):

  measure                                  sd      mu_r           mu_s           gamma
  ISO 4324 angle atan(2 H / D_tray) [deg]  0.38    +3.96 (10 SE)  +6.97 (18 SE)  +1.35 (3.6 SE)
  pile height H [mm]                       0.37    +3.80 (10 SE)  +6.60 (18 SE)  +1.30 (3.6 SE)
  flank-line angle, 20-80 % [deg]          0.89    +2.06 (2.3 SE) +4.33 (4.9 SE) -0.72 (-0.8 SE)
  Gaussian-fit angle (Xie's eq. 3)         -       the fit fails in 20 of the 48 views

Why not Xie's numbers: at `tiny` the heaps are flat (12-20 deg against Xie's 21-35 deg over
the same ranges), 3-5 particles high on the 100 mm tray, and 10-30 % of the 53 g spills
over its rim, so the heap's base is the tray and its height measures the angle, as ISO 4324
does (tan alpha = 2 h / d): that is the measure asserted.  The flank-line fit sees only a
few particle layers (between 20 and 80 % of 11-18 mm), so its spread is 2.3 times larger;
only its mu_s effect is beyond 3 SE at 2 seeds, and its gamma effect is within noise (about 4
seeds a level would bring mu_r's beyond 3 SE).  Xie's
Gaussian fit raised on such flat profiles when this was measured (commit 5426b2b; the
measurement wrapped it as NaN); since 36870bf the twin gives NaN for those views itself.  The ranking mu_s > mu_r differs from Xie's mu_r > mu_s: over these ranges demwarp's CDT rolling
friction moves the tiny heap much less than EDEM's did (Xie: +11 deg from mu_r 0 to 0.1,
here +4 deg), while mu_s moves it more (Xie +3, here +7).

Cost: one batch of 12 worlds of 1,500 spheres, 2 s simulated at dt 2.5e-5: 18 min on one
core of the 2-core CPU shared with other jobs (about 65 s a world alone), far beyond the
~2 minutes asked, which cannot hold even 2 seeds of 6 levels: hence ``slow``.  The test's
batch is the measured one (same sets, order and seeds 0 and 1).
"""

import math

import numpy as np
import pytest

from twins import funnel

pytestmark = [pytest.mark.xdist_group("funnel"), pytest.mark.slow]

CENTRE = {"mu_r": 0.05, "mu_s": 0.36, "surface_energy": 0.008}
RANGES = {"mu_r": (0.0, 0.1), "mu_s": (0.2, 0.52), "surface_energy": (0.0, 0.016)}
HELD = {"restitution": 0.55, "wall_restitution": 0.6, "wall_mu_s": 0.45, "wall_mu_r": 0.125}
SEEDS = (0, 1)


@pytest.fixture(scope="module")
def cells():
    sets, keys = [], []
    for f, levels in RANGES.items():
        for level, value in zip(("low", "high"), levels):
            for seed in SEEDS:
                sets.append({**HELD, **CENTRE, f: value})
                keys.append((f, level, seed))
    recs = funnel.run_funnel_batch(sets, "tiny", [k[2] for k in keys])
    out = {}
    for (f, level, _), rec in zip(keys, recs):
        out.setdefault((f, level), []).append(rec)
    return out


def _effects(cells, value):
    return {f: float(np.mean([value(r) for r in cells[(f, "high")]])
                     - np.mean([value(r) for r in cells[(f, "low")]])) for f in RANGES}


def iso_angle(rec):
    """ISO 4324's angle from the heap height over the tray's radius (the heap fills it)."""
    return math.degrees(math.atan(1e-3 * rec["pile_height_mm"] / funnel.get_preset("tiny").tray_radius))


def test_heaps_form_and_fill_the_tray(cells):
    for recs in cells.values():
        for rec in recs:
            assert rec["status"] == "ok" and rec["left_in_funnel"] == 0
            assert 20.0 < rec["heap_mass_g"] < 52.0      # some of the ~53 g spilled over the rim


def test_angle_rises_with_each_factor(cells):
    e = _effects(cells, iso_angle)
    assert e["mu_r"] > 0 and e["mu_s"] > 0 and e["surface_energy"] > 0, e


def test_ranking_at_tiny_is_mu_s_mu_r_gamma(cells):
    e = _effects(cells, iso_angle)
    assert e["mu_s"] > e["mu_r"] > e["surface_energy"], e


def test_flank_line_angle_rises_with_sliding_friction(cells):
    # the one flank-line effect beyond 3 SE at 2 seeds (mu_r 2.3 SE, gamma within noise)
    assert _effects(cells, lambda r: r["angle_of_repose_line_deg"])["mu_s"] > 0


@pytest.mark.xfail(strict=True, reason="Xie 2021 ranks mu_r > mu_s; at tiny over Xie's "
                   "ranges mu_s moves the heap about twice as much as mu_r (see the docstring)")
def test_ranking_of_xie_2021(cells):
    e = _effects(cells, iso_angle)
    assert e["mu_r"] > e["mu_s"] > e["surface_energy"], e
