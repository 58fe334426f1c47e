"""The dissertation's experiments (SPEC §7) reproduce the noiseless truth and
report the noisy behaviour honestly."""

import numpy as np
import pytest

from dichroma.synthetic import experiments


def column(table, name):
    return np.array([row[table.columns.index(name)] for row in table.rows])


@pytest.mark.parametrize("tilt", [0.0, experiments.ASYMMETRIC_TILT])
def test_separation_tables(tilt):
    table = experiments.separation_table(draws=200, seed=1, normal_tilt=tilt)
    assert [r[0] for r in table.rows] == ["max", "half", "mean"]
    np.testing.assert_allclose(column(table, "Rd without noise"), 100.0, rtol=1e-5)
    # SPEC §7: li2007 recovers Rd about 2 % low at ±5 % noise (the recommended mean threshold)
    mean_row = table.rows[2]
    assert -4.0 < mean_row[table.columns.index("err % median")] < -1.0
    assert table.rows[2][-1] == 100.54  # the published single draw beside ours


def test_specular_table():
    table = experiments.specular_table(draws=50, seed=2)
    assert len(table.rows) == 10
    np.testing.assert_allclose(column(table, "Rs no noise"), 255.0, rtol=1e-4)
    np.testing.assert_allclose(column(table, "σ no noise"), 10.0, rtol=1e-4)
    # errors grow with saturation: the 80 % row is worse than the 0 % row in spread
    sd = column(table, "Rs err % SD")
    assert sd[8] > sd[0]


def test_fresnel_tables():
    t62, t63 = experiments.fresnel_tables(draws=30, seed=3)
    np.testing.assert_allclose(column(t63, "n no noise"), 1.5)
    np.testing.assert_allclose(column(t63, "Rs no noise"), 255.0, rtol=1e-6)
    np.testing.assert_allclose(column(t63, "σ no noise"), 10.0, rtol=1e-6)
    # with F = 1 the rising Fresnel factor widens the fitted lobe: σ > 10 even without noise
    assert (column(t62, "σ no noise") > 10.0).all()
    # under noise the grid cannot pin n down, and the interval says so
    assert (column(t63, "interval hits grid end")[:8] > 0.5).all()


def test_run_all_and_json_ready():
    tables = experiments.run("all", draws=2, seed=0)
    assert [t.key for t in tables] == ["5.1", "7.1", "6.1", "6.2", "6.3"]
    import json

    json.dumps([t.as_dict() for t in tables])


def test_single_draw_columns_do_not_depend_on_the_number_of_draws():
    few, many = experiments.specular_table(draws=3, seed=5), experiments.specular_table(draws=40, seed=5)
    assert column(few, "Rs").tolist() == column(many, "Rs").tolist()
    a, b = experiments.separation_table(draws=3, seed=5), experiments.separation_table(draws=40, seed=5)
    assert column(a, "Rd with noise (1 draw)").tolist() == column(b, "Rd with noise (1 draw)").tolist()
