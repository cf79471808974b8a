"""The measured-data format: CSV, TOML and netCDF forms, unit checks, clear errors."""

import numpy as np
import pytest

from studies.measured import read_measured, write_measured

CSV = """# density_kg_m3 = 1580
# name = MCC
instrument,measure,rpm,orifice_mm,value,uncertainty,units,series
drum,dynamic_angle_deg,10,,37.9,0.5,deg,a
drum,dynamic_angle_deg,30,,48.6,0.5,degree,a
flow,mass_flow_g_s,,12,0.0101,0.0002,kg/s,
"""


def test_csv_reads_converts_units_and_round_trips(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text(CSV)
    m = read_measured(p)
    assert len(m) == 3 and m.material["density_kg_m3"] == 1580.0
    assert m.units.tolist() == ["deg", "deg", "g s-1"]
    assert m.value[2] == pytest.approx(10.1) and m.uncertainty[2] == pytest.approx(0.2)
    assert m.condition.tolist() == ["rpm", "rpm", "orifice_mm"]
    assert m.condition_values("drum") == [10.0, 30.0]
    back = read_measured(write_measured(m, tmp_path / "m.nc"))
    assert np.allclose(back.value, m.value) and back.series.tolist() == m.series.tolist()
    assert back.material["density_kg_m3"] == 1580.0


def test_wall_adhesion_is_a_measure(tmp_path):
    """Powder on the drum's wall is measured, not a missing angle: the image's outer-ring
    coverage and the bed's centre-of-mass angle are drum measures."""
    p = tmp_path / "m.csv"
    p.write_text("instrument,measure,rpm,value,uncertainty,units\n"
                 "drum,wall_coverage,10,0.9,0.05,1\ndrum,bed_angle_deg,10,31.0,1.0,deg\n")
    m = read_measured(p)
    assert m.measure.tolist() == ["wall_coverage", "bed_angle_deg"]
    assert m.units.tolist() == ["1", "deg"]


def test_toml_form_with_size_classes(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('[material]\ndensity_kg_m3 = 1500\npsd_um = [500, 1000]\n'
                 'psd_fractions = [0.5, 0.5]\n\n[[observation]]\ninstrument = "heap"\n'
                 'measure = "angle_of_repose_deg"\nvalue = 40.0\nuncertainty = 1.0\n'
                 'units = "deg"\n')
    m = read_measured(p)
    assert m.condition.tolist() == [""] and np.isnan(m.condition_value[0])
    assert m.material["psd_um"] == [500.0, 1000.0]


@pytest.mark.parametrize("row, message", [
    ("drum,dynamic_angle_deg,10,,37.9,-0.5,deg,", "line 2: uncertainty must be > 0"),
    ("drum,angle,10,,37.9,0.5,deg,", "line 2: measure 'angle' is not a drum measure"),
    ("mixer,dynamic_angle_deg,10,,37.9,0.5,deg,", "line 2: instrument 'mixer'"),
    ("drum,dynamic_angle_deg,,,37.9,0.5,deg,", "needs its condition 'rpm'"),
    ("drum,dynamic_angle_deg,10,,37.9,0.5,m/s,", "units 'm/s' do not fit"),
    ("drum,dynamic_angle_deg,10,,abc,0.5,deg,", "value 'abc' is not a number"),
    ("drum,dynamic_angle_deg,10,,540,0.5,deg,", "outside the plausible range 0-90 deg"),
    ("drum,dynamic_angle_deg,10,,-3,0.5,deg,", "outside the plausible range"),
    ("drum,dynamic_angle_deg,10,,54.9,0.1,rad,", "3145.54 deg is outside .*given in 'rad'"),
    ("drum,dynamic_angle_deg,10,,37,1e-30,deg,", "uncertainty 1e-30 deg"),
    ("drum,dynamic_angle_deg,10,,37,1e30,deg,", "is implausible"),
    ("drum,wall_coverage,10,,1.3,0.05,1,", "outside the plausible range 0-1 1"),
])
def test_bad_rows_are_named(tmp_path, row, message):
    p = tmp_path / "bad.csv"
    p.write_text("instrument,measure,rpm,orifice_mm,value,uncertainty,units,series\n" + row + "\n")
    with pytest.raises(ValueError, match=message):
        read_measured(p)


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        read_measured(tmp_path / "none.csv")
    p = tmp_path / "m.toml"
    p.write_text("[material]\ncolour = 'white'\n")
    with pytest.raises(ValueError, match="unknown material fact 'colour'"):
        read_measured(p)
    p = tmp_path / "m.xlsx"
    p.write_text("x")
    with pytest.raises(ValueError, match="unknown measured-data format"):
        read_measured(p)


def test_duplicates_unknown_keys_and_foreign_files_are_refused(tmp_path):
    head = "instrument,measure,rpm,orifice_mm,value,uncertainty,units,series\n"
    p = tmp_path / "m.csv"
    p.write_text(head + "drum,dynamic_angle_deg,10,,37,0.5,deg,a\n"
                        "drum,dynamic_angle_deg,10,,39,0.5,deg,a\n")
    with pytest.raises(ValueError, match="line 3 conflicts with .*line 2"):
        read_measured(p)
    p.write_text(head.replace("series", "seires") + "drum,dynamic_angle_deg,10,,37,0.5,deg,a\n")
    with pytest.raises(ValueError, match="unknown key 'seires'.*'notes'"):
        read_measured(p)
    p.write_text(head.replace("series", "notes") + "drum,dynamic_angle_deg,10,,37,0.5,deg,x\n")
    assert len(read_measured(p)) == 1                     # notes is free text
    secret = tmp_path.parent / "outside.csv"
    secret.write_text("root:x:0:0\ndaemon:x:1:1\n")
    p.write_text(f"# psd_csv = {secret}\n" + head + "drum,dynamic_angle_deg,10,,37,0.5,deg,a\n")
    with pytest.raises(ValueError, match="outside the data file's folder") as err:
        read_measured(p)
    assert "root:x" not in str(err.value)
    with pytest.raises(ValueError) as err:                # allowed, but never echoed
        read_measured(p, allow_outside=True)
    assert "root:x" not in str(err.value) and "xFmax" in str(err.value)
    fake = tmp_path / "m.nc"
    fake.write_text("this is text\n")
    with pytest.raises(ValueError, match="m.nc: not a readable netCDF file"):
        read_measured(fake)
