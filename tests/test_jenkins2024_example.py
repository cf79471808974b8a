"""The committed results of examples/jenkins2024 say what its README says."""

import importlib.util
from pathlib import Path

import pytest
import xarray as xr

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "jenkins2024"


def _compare():
    spec = importlib.util.spec_from_file_location("jenkins2024_compare", EXAMPLE / "compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_heap_sensitivity_file_layout():
    sens = xr.open_dataset(EXAMPLE / "heap-sensitivity.nc")
    assert sens.attrs["twin"] == "heap" and sens.attrs["preset"] == "tiny"
    assert set(sens["S"].dims) == {"measure", "term"}
    terms = sens["term"].values.tolist()
    assert terms[:4] == ["restitution", "mu_s", "mu_r", "ced"]
    assert "mu_r/ced" in terms
    assert {"angle_of_repose_deg", "angle_of_repose_flank_deg"} <= set(sens["measure"].values)
    assert int(sens["n_used"].sel(measure="angle_of_repose_deg")) == 756


def test_heap_indices_against_the_paper_as_the_readme_says():
    rows = {r["term"]: r for r in _compare().compare(EXAMPLE) if r["twin"] == "heap"}
    # the README's table (rounded to 3 decimals there)
    assert rows["mu_r"]["S"] == pytest.approx(0.446, abs=5e-4)
    assert rows["ced"]["S"] == pytest.approx(0.353, abs=5e-4)
    assert rows["mu_s"]["S"] == pytest.approx(0.034, abs=5e-4)
    assert rows["mu_r"]["outside"] is False and rows["restitution"]["outside"] is False
    assert rows["ced"]["outside"] is True and rows["mu_s"]["outside"] is True
    # the paper's order: mu_r and CED far above mu_s, restitution nothing
    s = {t: r["S"] for t, r in rows.items()}
    assert s["mu_r"] > s["ced"] > 5 * s["mu_s"] > 5 * s["restitution"]


def _fig12_means(name):
    """Mean angles per (mu_s, mu_r) of a committed Fig. 12 table (CED 2e4, CoR 0.5)."""
    import csv
    import statistics

    groups = {}
    with open(EXAMPLE / name) as f:
        for row in csv.DictReader(f):
            assert float(row["ced"]) == 2.0e4
            key = (float(row["mu_s"]), float(row["mu_r"]))
            groups.setdefault(key, []).append(row)
    return {k: {m: statistics.mean(float(r[m]) for r in rows)
                for m in ("angle_of_repose_deg", "angle_of_repose_flank_deg")}
            for k, rows in groups.items()}


def test_fig12_small_flank_fit_as_the_readme_says():
    """At `small`, with mu_s 0.15 as the paper's low-friction curve, the flank fit is
    within 2.5 deg of three of the paper's four values and misses the fourth (mu_s 1.0,
    mu_r 0.01) by over 10 deg; the triangle is steeper than the paper at all four."""
    means = _fig12_means("heap-fig12-small.csv")
    paper = _compare().FIG12
    flank = {k: means[k]["angle_of_repose_flank_deg"] - paper[k]
             for k in ((1.0, 0.01), (1.0, 0.2), (0.15, 0.01), (0.15, 0.2))}
    assert all(abs(flank[k]) < 2.5 for k in ((1.0, 0.2), (0.15, 0.01), (0.15, 0.2))), flank
    assert flank[(1.0, 0.01)] < -10.0
    assert all(means[k]["angle_of_repose_deg"] > paper[k] for k in flank)
    # the low-friction curve at mu_s 0.2 is steeper than the paper's at mu_r 0.2
    assert means[(0.2, 0.2)]["angle_of_repose_flank_deg"] - paper[(0.2, 0.2)] > 5.0


def test_fig12_paper_flank_fit_as_the_readme_says():
    """At `paper` (the reference's particles, H100, 2 seeds), with mu_s 0.15 as the
    paper's low-friction curve, the flank fit lies within 4.5 deg of all four quoted
    values (mean absolute difference 2.3 deg), the triangle 3-12 deg above them (mean
    8.3), and the triangle's gap grows with mu_r at mu_s 1.0 (+3.0 to +7.2)."""
    means = _fig12_means("heap-fig12-paper.csv")
    paper = _compare().FIG12
    points = ((1.0, 0.01), (1.0, 0.2), (0.15, 0.01), (0.15, 0.2))
    flank = [means[k]["angle_of_repose_flank_deg"] - paper[k] for k in points]
    triangle = [means[k]["angle_of_repose_deg"] - paper[k] for k in points]
    assert max(abs(d) for d in flank) < 4.5, flank
    assert sum(abs(d) for d in flank) / 4 == pytest.approx(2.33, abs=0.01)
    assert min(triangle) > 2.9 and sum(triangle) / 4 == pytest.approx(8.30, abs=0.01)
    assert triangle[1] - triangle[0] > 4.0
    # the paper's rise with rolling friction at mu_s 1.0 (17.1 deg), by the flank fit
    rise = (means[(1.0, 0.2)]["angle_of_repose_flank_deg"]
            - means[(1.0, 0.01)]["angle_of_repose_flank_deg"])
    assert rise == pytest.approx(20.04, abs=0.01)
