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
