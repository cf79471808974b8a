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


def test_sensitivity_file_layout():
    """One file per twin, `S[measure, term]` with terms named after the parameters, the
    drum along its three speeds and the flow along its seven orifices, the whole grid."""
    for name, twin, preset, extra in (("heap-sensitivity.nc", "heap", "small", None),
                                      ("heap-tiny-sensitivity.nc", "heap", "tiny", None),
                                      ("drum-sensitivity.nc", "drum", "tiny", "rpm"),
                                      ("flow-sensitivity.nc", "flow", "tiny", "orifice_mm")):
        sens = xr.load_dataset(EXAMPLE / name)
        assert sens.attrs["twin"] == twin and sens.attrs["preset"] == preset, name
        assert set(sens["S"].dims) == {"measure", "term"} | ({extra} if extra else set())
        terms = sens["term"].values.tolist()
        assert terms[:4] == ["restitution", "mu_s", "mu_r", "ced"] and "mu_r/ced" in terms
    heap = xr.load_dataset(EXAMPLE / "heap-sensitivity.nc")
    assert {"angle_of_repose_deg", "angle_of_repose_flank_deg"} <= set(heap["measure"].values)
    assert int(heap["n_used"].sel(measure="angle_of_repose_deg")) == 756
    drum = xr.load_dataset(EXAMPLE / "drum-sensitivity.nc")
    assert drum["rpm"].values.tolist() == [10.0, 30.0, 50.0]
    # samples are left out only at the speed where they were unsteady
    used = drum["n_used"].sel(measure="dynamic_angle_deg").values.tolist()
    assert used == [587, 752, 756]
    flow = xr.load_dataset(EXAMPLE / "flow-sensitivity.nc")
    assert flow["orifice_mm"].values.tolist() == [2.0, 4.0, 8.0, 12.0, 18.0, 22.0, 28.0]
    assert int(flow["n_used"].sel(measure="mass_flow_g_s", orifice_mm=28.0)) == 756


def _rows(twin):
    return [r for r in _compare().compare(EXAMPLE) if r["twin"] == twin]


def test_heap_indices_against_the_paper_as_the_readme_says():
    rows = {r["term"]: r for r in _rows("heap")}
    # the README's table (rounded to 3 decimals there), at `small`
    assert rows["mu_r"]["S"] == pytest.approx(0.436, abs=5e-4)
    assert rows["ced"]["S"] == pytest.approx(0.345, abs=5e-4)
    assert rows["mu_s"]["S"] == pytest.approx(0.061, abs=5e-4)
    assert [rows[t]["outside"] for t in ("mu_r", "ced", "mu_s", "restitution")] == \
        [False, True, False, False]
    # the paper's order: mu_r and CED far above mu_s, restitution nothing
    s = {t: r["S"] for t, r in rows.items()}
    assert s["mu_r"] > s["ced"] > 5 * s["mu_s"] > 5 * s["restitution"]
    # at `tiny` sliding friction's index was half the paper's; cohesion's gap is the same
    tiny = xr.load_dataset(EXAMPLE / "heap-tiny-sensitivity.nc")["S"].sel(
        measure="angle_of_repose_deg")
    assert float(tiny.sel(term="mu_s")) == pytest.approx(0.034, abs=5e-4)
    assert float(tiny.sel(term="ced")) == pytest.approx(0.353, abs=5e-4)


def test_drum_indices_follow_the_papers_trends_with_speed_as_the_readme_says():
    rows = {(r["measure"], r["rpm"], r["term"]): r for r in _rows("drum")}
    sens = xr.load_dataset(EXAMPLE / "drum-sensitivity.nc")["S"].sel(
        measure="dynamic_angle_deg")
    mu_s = sens.sel(term="mu_s").values
    mu_r = sens.sel(term="mu_r").values
    # the paper: mu_s rises (0.12 to 0.26) and mu_r falls (0.51 to 0.30) from 10 to 50 rpm
    assert mu_s[0] < mu_s[1] < mu_s[2] and mu_r[0] > mu_r[1] > mu_r[2]
    assert mu_s.round(3).tolist() == [0.202, 0.343, 0.446]
    assert mu_r.round(3).tolist() == [0.325, 0.215, 0.087]
    # but at other levels: sliding friction above the paper, rolling friction and
    # cohesion below it, beyond the intervals
    assert rows[("dynamic_angle_deg", 30.0, "mu_s")]["diff"] == pytest.approx(0.203, abs=5e-4)
    assert rows[("dynamic_angle_deg", 30.0, "mu_r")]["diff"] == pytest.approx(-0.255, abs=5e-4)
    assert rows[("cohesive_index", 30.0, "ced")]["S"] == pytest.approx(0.117, abs=5e-4)
    assert all(rows[(m, 30.0, t)]["outside"] for m, t in
               (("dynamic_angle_deg", "mu_s"), ("dynamic_angle_deg", "mu_r"),
                ("cohesive_index", "ced")))
    assert rows[("cubic_a", 10.0, "restitution")]["S"] < 0.01


def test_flow_indices_and_beverloo_c_as_the_readme_says():
    rows = {r["term"]: r for r in _rows("flow")}
    assert rows["ced"]["S"] == pytest.approx(0.041, abs=5e-4)
    assert rows["mu_r"]["S"] == pytest.approx(0.054, abs=5e-4)
    # the flow rate at the largest orifice has the paper's order for C
    w = xr.load_dataset(EXAMPLE / "flow-sensitivity.nc")["S"].sel(
        measure="mass_flow_g_s", orifice_mm=28.0)
    got = {t: float(w.sel(term=t)) for t in ("ced", "mu_r", "mu_s", "restitution")}
    assert got["ced"] == pytest.approx(0.541, abs=5e-4)
    assert got["mu_r"] == pytest.approx(0.239, abs=5e-4)
    assert got["ced"] > got["mu_r"] > 5 * max(got["mu_s"], got["restitution"])
    table = {(r["measure"], r["n_flowing"]): r
             for r in _compare().beverloo_table(EXAMPLE / "flow-beverloo-tiny.csv")}
    assert table[("beverloo_c", 0)]["n"] == 488 and table[("beverloo_c", 4)]["n"] == 120
    four = table[("beverloo_c_flowing", 4)]
    assert (round(four["p05"], 2), round(four["median"], 2), round(four["p95"], 2)) == \
        (0.35, 0.44, 0.57)
    bulk = table[("beverloo_c", 4)]
    assert (round(bulk["p05"], 2), round(bulk["p95"], 2)) == (0.37, 0.69)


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
