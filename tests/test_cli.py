"""The command-line interface end to end: synth → estimate → parameters checked
against the truth; experiments; bad input gives exit code 2 and one line on stderr."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import dichroma
from dichroma.cli import app
from dichroma.models.reflection import fresnel
from dichroma.synthetic import measurements as synth
from dichroma.synthetic.measurements import measurement

#: Small scans keep the CLI tests quick: 2 × 3 points, 4 bands.
SMALL = ["--lines", "2", "--pixels", "3", "--wavelengths", "400:700:100"]


@pytest.fixture
def run():
    runner = CliRunner()

    def invoke(*args):
        return runner.invoke(app, [str(a) for a in args])

    return invoke


def open_truth(path):
    """The ``--truth`` file: the true parameters under the parameters' names (titled a truth)."""
    path = Path(path)
    ds = xr.open_zarr(path) if path.suffix == ".zarr" else xr.open_dataset(path, engine="h5netcdf")
    return ds.load()


def rel(a, b):
    return np.abs(np.asarray(a, float) / np.asarray(b, float) - 1.0)


def assert_clean_failure(result, *names):
    """Exit code 2, one line on stderr naming what is wrong, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)


def hidden_leftovers(folder):
    return [p for p in os.listdir(folder) if p.startswith(".")]


# --------------------------------------------------------------------------- synth → estimate


@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
@pytest.mark.slow
def test_synth_then_estimate_recovers_truth(run, tmp_path, suffix):
    meas, truth, out = tmp_path / f"m{suffix}", tmp_path / f"t{suffix}", tmp_path / f"p{suffix}"
    result = run(
        "synth",
        meas,
        *SMALL,
        "--tilt",
        "-10:10",
        "--saturation",
        "0.3",
        "--rs",
        "200",
        "--sigma",
        "8",
        "--truth",
        truth,
    )
    assert result.exit_code == 0, result.output
    assert str(meas) in result.stdout and "saturated" in result.stdout
    m = dichroma.open_measurement(meas)
    assert m["saturated"].any()
    np.testing.assert_array_equal(m["normal_tilt"].isel(line=0), [-10.0, 0.0, 10.0])
    np.testing.assert_array_equal(m["wavelength"], [400.0, 500.0, 600.0, 700.0])

    result = run("estimate", meas, "-o", out, "--threshold", "half")
    assert result.exit_code == 0, result.output
    assert "24 curves" in result.stdout and str(out) in result.stdout and "OK 24" in result.stdout
    params = dichroma.open_parameters(out).load()
    t = open_truth(truth)
    assert (params["status"] == 0).all()
    assert rel(params["diffuse_reflectance"], t["diffuse_reflectance"]).max() < 1e-5
    assert rel(params["specular_reflectance_point"], t["specular_reflectance_point"]).max() < 1e-4
    assert rel(params["roughness_point"], t["roughness_point"]).max() < 1e-4
    np.testing.assert_array_equal(t["specular_reflectance_point"], 200.0)
    np.testing.assert_array_equal(t["roughness_point"], 8.0)
    assert params.attrs["threshold"] == "half"
    assert params.attrs["source"] == str(meas)
    assert hidden_leftovers(tmp_path) == []


def test_synth_rd_from_csv(run, tmp_path):
    csv = tmp_path / "rd.csv"
    csv.write_text("# wavelength,value\n380,20\n780,100\n")
    meas, truth, out = tmp_path / "m.nc", tmp_path / "t.nc", tmp_path / "p.nc"
    assert run("synth", meas, *SMALL, "--rd", csv, "--truth", truth).exit_code == 0
    t = open_truth(truth)
    want = np.interp([400.0, 500.0, 600.0, 700.0], [380.0, 780.0], [20.0, 100.0])
    np.testing.assert_allclose(t["diffuse_reflectance"].isel(line=1, pixel=2), want, rtol=1e-12)
    assert run("estimate", meas, "-o", out).exit_code == 0
    params = dichroma.open_parameters(out)
    assert rel(params["diffuse_reflectance"], t["diffuse_reflectance"]).max() < 1e-5


def test_wavelength_list_and_incidence_range(run, tmp_path):
    meas = tmp_path / "m.nc"
    result = run(
        "synth", meas, "--lines", "1", "--pixels", "1", "--wavelengths", "450,550,650", "--incidence", "-80:80:1"
    )
    assert result.exit_code == 0, result.output
    m = dichroma.open_measurement(meas)
    np.testing.assert_array_equal(m["wavelength"], [450.0, 550.0, 650.0])
    np.testing.assert_allclose(m["incidence"], np.arange(-80.0, 80.5, 1.0))


@pytest.mark.slow
def test_fresnel_estimate(run, tmp_path):
    meas, truth, out = tmp_path / "m.zarr", tmp_path / "t.zarr", tmp_path / "p.zarr"
    # the dissertation's specular-only Fresnel curve, peak 255 (Table 6.3)
    rs = 255.0 / float(fresnel(1.5, 0.0))
    assert run("synth", meas, *SMALL, "--rd", "0", "--rs", rs, "--n", "1.5", "--truth", truth).exit_code == 0
    # floor 0.1: see test_estimate.test_noiseless_fresnel_estimate_recovers_index
    result = run("estimate", meas, "-o", out, "--fresnel", "estimate", "--floor", "0.1")
    assert result.exit_code == 0, result.output
    params = dichroma.open_parameters(out).load()
    np.testing.assert_array_equal(params["refractive_index"], 1.5)
    np.testing.assert_array_equal(open_truth(truth)["refractive_index"], 1.5)
    interval = params["refractive_index_interval"]
    assert (interval.sel(bound="low") <= 1.5).all() and (interval.sel(bound="high") >= 1.5).all()
    assert rel(params["specular_reflectance_point"], rs).max() < 1e-4
    assert params.attrs["fresnel"] == "estimate"
    text = " ".join(result.stdout.split())
    width = float(np.median(interval.diff("bound").values))
    assert "median refractive_index: 1.5 " in text and f"interval of n: {width:.3g}" in text


def test_fresnel_given(run, tmp_path):
    meas, truth, out = tmp_path / "m.nc", tmp_path / "t.nc", tmp_path / "p.nc"
    assert run("synth", meas, *SMALL, "--rs", "1000", "--n", "1.5", "--truth", truth).exit_code == 0
    result = run("estimate", meas, "-o", out, "--fresnel", "1.5")
    assert result.exit_code == 0, result.output
    params = dichroma.open_parameters(out).load()
    t = open_truth(truth)
    assert rel(params["specular_reflectance_point"], 1000.0).max() < 1e-4
    assert rel(params["roughness_point"], 10.0).max() < 1e-4
    assert rel(params["diffuse_reflectance"], t["diffuse_reflectance"]).max() < 1e-5
    assert params["refractive_index"].isnull().all()
    assert "refractive_index_interval" not in params
    assert params.attrs["fresnel"] == "1.5"


def test_estimate_overwrites_output(run, tmp_path):
    meas, out = tmp_path / "m.zarr", tmp_path / "p.zarr"
    assert run("synth", meas, *SMALL, "--rd", "50").exit_code == 0
    assert run("estimate", meas, "-o", out).exit_code == 0
    assert run("synth", meas, *SMALL, "--rd", "70").exit_code == 0
    assert run("estimate", meas, "-o", out).exit_code == 0
    assert rel(dichroma.open_parameters(out)["diffuse_reflectance"], 70.0).max() < 1e-5
    assert sorted(os.listdir(tmp_path)) == ["m.zarr", "p.zarr"]


@pytest.mark.parametrize("depth", [0, 1, 7])
def test_estimate_interrupted(run, tmp_path, monkeypatch, depth):
    """Ctrl-C gives exit code 130 and says how to finish, also when it comes back from a
    compiled kernel as a chain of SystemErrors (one per frame Numba crosses: seven were seen
    from ``solve_points``) caused by the KeyboardInterrupt."""
    from dichroma import stream

    meas, out = tmp_path / "m.zarr", tmp_path / "p.zarr"
    assert run("synth", meas, *SMALL).exit_code == 0

    def wrap(level):
        if level == 0:
            raise KeyboardInterrupt
        try:
            wrap(level - 1)
        except (KeyboardInterrupt, SystemError) as exc:
            raise SystemError("CPUDispatcher(solve_points) returned a result with an exception set") from exc

    monkeypatch.setattr(stream, "estimate_store", lambda *args, **kwargs: wrap(depth))
    result = run("estimate", meas, "-o", out)
    assert result.exit_code == 130
    assert "interrupted" in result.output and "run the same command again" in result.output


def test_calibrate_interrupted_says_so(run, tmp_path, monkeypatch):
    """Ctrl-C in a command other than estimate: one line and exit code 130, no traceback."""
    from dichroma.acquisition import calibration

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(calibration, "calibrate", interrupted)
    result = run("calibrate", tmp_path / "acquisition.toml", "-o", tmp_path / "m.zarr")
    assert result.exit_code == 130
    assert "error: interrupted" in result.output
    assert not (tmp_path / "m.zarr").exists()


def test_a_system_error_without_an_interrupt_is_not_called_one(run, tmp_path, monkeypatch):
    from dichroma import stream

    meas, out = tmp_path / "m.zarr", tmp_path / "p.zarr"
    assert run("synth", meas, *SMALL).exit_code == 0

    def broken(*args, **kwargs):
        try:
            raise ValueError("inside")
        except ValueError as exc:
            raise SystemError("CPUDispatcher(solve_points) returned a result with an exception set") from exc

    monkeypatch.setattr(stream, "estimate_store", broken)
    result = run("estimate", meas, "-o", out)
    assert result.exit_code != 130 and isinstance(result.exception, SystemError)


# --------------------------------------------------------------------------- experiments


def test_experiment_separation_json(run, tmp_path):
    path = tmp_path / "out" / "tables.json"
    result = run("experiment", "separation", "--draws", "3", "--json", path)
    assert result.exit_code == 0, result.output
    assert "Table 5.1" in result.stdout
    payload = json.loads(path.read_text())
    assert payload["draws"] == 3
    tables = payload["tables"]
    assert "5.1" in tables
    found = []
    for table in tables.values():
        if "Rd without noise" in table["columns"]:
            col = table["columns"].index("Rd without noise")
            for row in table["rows"]:
                found.append(row[col])
    assert len(found) == 3  # one per threshold
    assert rel(found, 100.0).max() < 1e-5
    assert hidden_leftovers(path.parent) == []


@pytest.mark.slow
def test_experiment_all(run):
    result = run("experiment", "all", "--draws", "2")
    assert result.exit_code == 0, result.output
    for key in ("5.1", "7.1", "6.1", "6.2", "6.3"):
        assert f"Table {key}" in result.stdout, key


def test_experiment_draws_below_two(run):
    result = run("experiment", "separation", "--draws", "1")
    assert result.exit_code == 2
    assert "--draws" in result.stderr and "Traceback" not in result.output


def test_version_subprocess():
    result = subprocess.run(
        [sys.executable, "-m", "dichroma.cli", "--version"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"dichroma {dichroma.__version__}"
    script = Path(sys.executable).with_name("dichroma")
    if script.exists():
        result = subprocess.run([str(script), "--version"], capture_output=True, text=True, timeout=60)
        assert result.returncode == 0 and result.stdout.strip() == f"dichroma {dichroma.__version__}"


def test_version_runner(run):
    result = run("--version")
    assert result.exit_code == 0 and result.stdout.strip() == f"dichroma {dichroma.__version__}"


# --------------------------------------------------------------------------- bad input


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A measurement, a parameters file, a random-bytes .nc and a NaN-holding measurement."""
    folder = tmp_path_factory.mktemp("cli_files")
    meas, _ = measurement(shape=(1, 2), wavelengths=[500.0, 600.0])
    dichroma.save_dataset(meas, folder / "m.nc")
    dichroma.save_dataset(dichroma.estimate(meas), folder / "p.nc")
    (folder / "x.nc").write_bytes(np.random.default_rng(0).bytes(2048))
    bad = meas.copy(deep=True)
    bad["reflection"][dict(line=0, pixel=1, wavelength=0, incidence=5)] = np.nan
    dichroma.save_dataset(bad, folder / "nan.nc")
    other, _ = measurement(shape=(2, 2), wavelengths=[500.0, 600.0])
    dichroma.save_dataset(other, folder / "other.nc")
    (folder / "notes.txt").write_text("hello")
    return folder


@pytest.mark.parametrize(
    "args, names",
    [
        (["estimate", "{f}/nothere.nc", "-o", "{o}/p.nc"], ["{f}/nothere.nc", "no such file"]),
        (["estimate", "{f}/nothere.zarr", "-o", "{o}/p.nc"], ["{f}/nothere.zarr", "no such file"]),
        (["estimate", "{f}/notes.txt", "-o", "{o}/p.nc"], ["{f}/notes.txt", "unknown file type"]),
        (["estimate", "{f}/p.nc", "-o", "{o}/p.nc"], ["{f}/p.nc", "not a dichroma measurement"]),
        (["estimate", "{f}/x.nc", "-o", "{o}/p.nc"], ["{f}/x.nc", "cannot be read"]),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--fresnel", "foo"], ["fresnel", "'foo'"]),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--fresnel", "-1"], ["fresnel"]),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--floor", "2"], ["floor"]),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--max-iter", "1"], ["max_iter"]),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.txt"], ["{o}/p.txt", "unknown file type"]),
        (
            ["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--specular-threshold", "-1"],
            ["specular_threshold", "at least 0"],
        ),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--memory", "2XB"], ["memory", "'2XB'"]),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--workers", "2"], ["--workers 2 needs a .zarr output"]),
        (["estimate", "{f}/m.nc", "-o", "{o}/p.nc", "--scheduler", "tcp://x:1"], ["--scheduler needs a .zarr output"]),
        (["simulate", "{f}/notes.txt"], ["notes.txt: is a file"]),
        (["render", "{f}/p.nc", "-o", "{o}/u.png", "--linear", "{o}/u.png"], ["--linear and -o name the same file"]),
        (["render", "{f}/p.nc", "-o", "{o}/u.png", "--light-deg", "200"], ["--light-deg", "200"]),
        (["render", "{f}/p.nc", "-o", "{o}/u.png", "--illuminant", "{o}/nope.csv"], ["nope.csv: no such file"]),
        (["demo", "{f}/notes.txt"], ["notes.txt: is a file"]),
        (["materials", "{f}/p.nc", "-o", "{o}/m.csv"], ["{o}/m.csv", ".nc"]),
        (["materials", "{f}/p.nc", "-o", "{f}/m.nc"], ["{f}/m.nc", "holds a measurement"]),
        (["materials", "{f}/p.nc", "-o", "{o}/m.nc", "--count", "1000"], ["--count must be 1 to"]),
        (["export", "{f}/p.nc", "--format", "exr", "-o", "{f}"], ["{f}", "no exr export writes"]),
        (["materials", "{f}/nothere.nc", "-o", "{o}/m.nc"], ["{f}/nothere.nc", "no such file"]),
        (["materials", "{f}/p.nc", "-o", "{o}/m.nc", "--library", "nope"], ["library", "'nope'"]),
        (["materials", "{f}/p.nc", "-o", "{o}/m.nc", "--library", "{o}/lib.csv"], ["lib.csv: no such file"]),
        (["report", "{f}/m.nc", "{f}/p.nc", "-o", "{o}/r.html", "--materials", "{o}/x.nc"], ["x.nc: no such file"]),
        (
            ["report", "{f}/m.nc", "{f}/p.nc", "-o", "{o}/r.html", "--materials", "{f}/p.nc"],
            ["not a file of dichroma materials"],
        ),
        (["view", "{f}/p.nc", "-o", "{o}/v.png"], ["{o}/v.png", ".html"]),
        (["view", "{f}/p.nc", "-o", "{o}/v.html", "--measurement", "{f}/other.nc"], ["not of the same scan"]),
        (["view", "{f}/nothere.nc", "-o", "{o}/v.html"], ["{f}/nothere.nc", "no such file"]),
        (["view", "{f}/p.nc", "-o", "{o}/v.html", "--illuminant", "{o}/nope.csv"], ["nope.csv: no such file"]),
        (["view", "{f}/m.nc", "-o", "{o}/v.html"], ["{f}/m.nc", "not a dichroma parameters file"]),
        (["export", "{f}/p.nc", "--format", "gltf", "-o", "{o}/x.gltf"], ["{o}/x.gltf", ".glb"]),
        (["export", "{f}/p.nc", "--format", "exr", "-o", "{o}/x.exr"], ["{o}/x.exr", "folder"]),
        (["export", "{f}/nothere.nc", "--format", "gltf", "-o", "{o}/x.glb"], ["{f}/nothere.nc", "no such file"]),
        (["export", "{f}/p.nc", "--format", "gltf", "-o", "{o}/x.glb", "--light-deg", "95"], ["--light-deg", "95"]),
        (["export", "{f}/notes.txt", "--format", "mitsuba", "-o", "{o}/scene"], ["{f}/notes.txt"]),
        (["synth", "{o}/m.nc", "--tilt", "abc"], ["--tilt", "'abc'"]),
        (["synth", "{o}/m.nc", "--tilt", "1:2:3"], ["--tilt"]),
        (["synth", "{o}/m.nc", "--wavelengths", "1:2"], ["--wavelengths", "'1:2'"]),
        (["synth", "{o}/m.nc", "--wavelengths", "700:400:10"], ["--wavelengths"]),
        (["synth", "{o}/m.nc", "--wavelengths", "400:700:0"], ["--wavelengths"]),
        (["synth", "{o}/m.nc", "--wavelengths", "a,b"], ["--wavelengths"]),
        (["synth", "{o}/m.nc", "--wavelengths", "500,400"], ["wavelengths"]),
        (["synth", "{o}/m.nc", "--incidence", "0:10:20"], ["incidence"]),
        (["synth", "{o}/m.nc", "--rd", "nonexistent.csv"], ["--rd", "nonexistent.csv"]),
        (["synth", "{o}/m.nc", "--rd", "{f}/notes.txt"], ["{f}/notes.txt"]),
        (["synth", "{o}/m.txt"], ["{o}/m.txt", "unknown file type"]),
        (["synth", "{o}/m.nc", "--truth", "{o}/t.txt"], ["{o}/t.txt"]),
        (["synth", "{o}/m.nc", "--saturation", "1.5"], ["saturation"]),
        (["synth", "{o}/m.nc", "--noise", "-0.1"], ["noise"]),
        (["synth", "{o}/m.nc", "--lines", "0"], ["lines"]),
    ],
)
def test_bad_input_exits_2_with_one_line(run, files, tmp_path, args, names):
    out = tmp_path / "out"
    out.mkdir()
    fill = lambda s: s.format(f=files, o=out)  # noqa: E731
    result = run(*map(fill, args))
    assert_clean_failure(result, *map(fill, names))
    if args[0] == "estimate":  # nothing written, not even a temporary
        assert os.listdir(out) == []


def test_curves_not_finite_are_noted_not_fatal(run, files, tmp_path):
    """The estimate goes on; the curve is INVALID_INPUT, and a note says how many and where."""
    result = run("estimate", files / "nan.nc", "-o", tmp_path / "p.nc")
    assert result.exit_code == 0, result.output
    text = " ".join(result.stdout.split())
    assert (
        f"note: 1 curves hold NaN or ±inf samples in {files / 'nan.nc'} and were not fitted (INVALID_INPUT), "
        "the first at line 0, pixel 1, wavelength 500 nm" in text
    )
    assert "INVALID_INPUT 1" in text
    params = dichroma.open_parameters(tmp_path / "p.nc")
    assert int(params["status"][dict(line=0, pixel=1, wavelength=0)]) == 7


def test_csv_outside_the_wavelengths(run, tmp_path):
    csv = tmp_path / "rd.csv"
    csv.write_text("500,20\n600,100\n")
    result = run("synth", tmp_path / "m.nc", "--rd", csv)
    assert_clean_failure(result, str(csv), "500–600 nm")
    assert not (tmp_path / "m.nc").exists()


@pytest.mark.parametrize("option, value", [("--threshold", "foo"), ("--aggregate", "foo"), ("--method", "foo")])
def test_bad_choice_is_a_usage_error(run, files, tmp_path, option, value):
    """Choices Typer checks itself: exit 2 naming the option (a Click usage box, not one line)."""
    result = run("estimate", files / "m.nc", "-o", tmp_path / "p.nc", option, value)
    assert result.exit_code == 2
    assert option in result.stderr and value in result.stderr
    assert "Traceback" not in result.output
    assert not (tmp_path / "p.nc").exists()


def test_missing_output_option(run, files):
    result = run("estimate", files / "m.nc")
    assert result.exit_code == 2 and "--output" in result.stderr


def test_unwritable_output_exits_2(run, tmp_path):
    (tmp_path / "afile").write_text("not a folder")
    result = run("synth", tmp_path / "afile" / "m.nc", *SMALL)
    assert_clean_failure(result, "afile")


@pytest.mark.parametrize(
    "option, value", [("--sigma", "0"), ("--n", "0"), ("--n", "-1"), ("--n", "0.5"), ("--n", "1"), ("--noise", "nan")]
)
def test_synth_rejects_impossible_parameters(run, tmp_path, option, value):
    result = run("synth", tmp_path / "m.nc", *SMALL, option, value)
    assert_clean_failure(result, option.lstrip("-"))
    assert not (tmp_path / "m.nc").exists()


def test_experiment_plot_writes_a_png(tmp_path):
    from matplotlib.image import imread
    from typer.testing import CliRunner

    from dichroma.cli import app

    result = CliRunner().invoke(app, ["experiment", "specular", "--draws", "3", "--plot", str(tmp_path / "sat.png")])
    assert result.exit_code == 0, result.output
    assert imread(tmp_path / "sat.png").std() > 0.05
    bad = CliRunner().invoke(app, ["experiment", "separation", "--draws", "3", "--plot", str(tmp_path / "x.png")])
    assert bad.exit_code == 2


@pytest.mark.slow
def test_censored_microfacet_joint_from_the_command_line(run, tmp_path):
    meas, truth, out, report = tmp_path / "m.nc", tmp_path / "t.nc", tmp_path / "p.zarr", tmp_path / "r.html"
    assert (
        run(
            "synth",
            meas,
            *SMALL,
            "--rd",
            "0.5",
            "--rs",
            "1",
            "--n",
            "1.6",
            "--sigma",
            "8",
            "--model",
            "microfacet",
            "--saturation",
            "0.3",
            "--truth",
            truth,
        ).exit_code
        == 0
    )
    result = run("estimate", meas, "-o", out, "--method", "censored", "--model", "microfacet", "--joint")
    assert result.exit_code == 0, result.output
    assert "refractive_index_point" in result.output
    params = dichroma.open_parameters(out).load()
    assert params.attrs["method"] == "censored" and params.attrs["model"] == "microfacet" and params.attrs["joint"] == 1
    np.testing.assert_allclose(params["refractive_index_point"], 1.6, rtol=1e-6)
    np.testing.assert_allclose(params["beckmann_m_point"], np.radians(8.0), rtol=1e-6)
    np.testing.assert_allclose(params["diffuse_reflectance"], 0.5, rtol=1e-6)
    # shared by the wavelengths of a point
    assert float(params["refractive_index"].std("wavelength").max()) == 0.0
    assert params["refractive_index_interval"].dims[-1] == "bound"
    for name in ("diffuse_reflectance_sd", "roughness_point_sd", "refractive_index_point_sd"):
        assert np.isfinite(params[name]).all(), name
    assert run("report", meas, out, "-o", report, "--truth", truth).exit_code == 0
    text = report.read_text()
    assert "Uncertainty" in text and "width of the 95 % interval of n" in text


@pytest.mark.slow
def test_render_and_report_read_urls(run, tmp_path):
    """render and report open a .zarr measurement and parameters by fsspec URL as estimate
    does, to the same pictures as by path."""
    meas, params = tmp_path / "m.zarr", tmp_path / "p.zarr"
    assert run("synth", meas, *SMALL).exit_code == 0
    meas_url, params_url = meas.resolve().as_uri(), params.resolve().as_uri()
    assert meas_url.startswith("file:///")
    assert run("estimate", meas_url, "-o", params_url).exit_code == 0
    for source, png in ((params, tmp_path / "path.png"), (params_url, tmp_path / "url.png")):
        result = run("render", source, "-o", png, "--kind", "diffuse")
        assert result.exit_code == 0, result.output
    assert (tmp_path / "path.png").read_bytes() == (tmp_path / "url.png").read_bytes()
    result = run("report", meas_url, params_url, "-o", tmp_path / "r.html")
    assert result.exit_code == 0, result.output
    assert params_url in (tmp_path / "r.html").read_text()
    missing = run("render", (tmp_path / "none.zarr").resolve().as_uri(), "-o", tmp_path / "x.png")
    assert missing.exit_code == 2 and "none.zarr" in missing.output


def test_render_maps(run, tmp_path):
    """--kind rs, sigma and status write the map of plots.parameter_map, byte for byte."""
    from dichroma.appearance.plots import parameter_map

    meas, params = tmp_path / "m.nc", tmp_path / "p.nc"
    assert run("synth", meas, *SMALL).exit_code == 0
    assert run("estimate", meas, "-o", params).exit_code == 0
    for kind, name in (("rs", "specular_reflectance_point"), ("sigma", "roughness_point"), ("status", "status")):
        png = tmp_path / f"{kind}.png"
        result = run("render", params, "-o", png, "--kind", kind)
        assert result.exit_code == 0, result.output
        parameter_map(dichroma.open_parameters(params).load(), name, tmp_path / f"{kind}-direct.png")
        assert png.read_bytes() == (tmp_path / f"{kind}-direct.png").read_bytes()
    # an opened-up picture: one square of about --width / lines pixels per point
    from PIL import Image

    params_ds = dichroma.open_parameters(params)
    lines, pixels = params_ds.sizes["line"], params_ds.sizes["pixel"]
    assert run("render", params, "-o", tmp_path / "o.png", "--kind", "opened", "--width", "200").exit_code == 0
    side = round(200 / lines)
    assert Image.open(tmp_path / "o.png").size == (lines * side, pixels * side)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--model", "microfacet"], "needs method"),
        (["--joint"], "joint fits need"),
        (["--method", "censored", "--fresnel", "estimate"], "li2007 grid"),
    ],
)
def test_incompatible_estimator_options(run, tmp_path, args, message):
    meas = tmp_path / "m.nc"
    assert run("synth", meas, *SMALL).exit_code == 0
    result = run("estimate", meas, "-o", tmp_path / "p.nc", *args)
    assert result.exit_code == 2 and message in result.output
    assert "Traceback" not in result.output and not (tmp_path / "p.nc").exists()


def test_a_csv_may_start_with_a_header_line(run, tmp_path):
    """As the README names the columns: ``wavelength,value``; the values are interpolated."""
    csv = tmp_path / "rd.csv"
    csv.write_text("wavelength,value\n# a comment\n400,20\n700,80\n")
    assert (
        run(
            "synth", tmp_path / "m.nc", "--rd", csv, "--wavelengths", "400:700:100", "--truth", tmp_path / "t.nc"
        ).exit_code
        == 0
    )
    truth = xr.open_dataset(tmp_path / "t.nc", engine="h5netcdf")
    np.testing.assert_allclose(truth["diffuse_reflectance"].isel(line=0, pixel=0), [20, 40, 60, 80])


@pytest.mark.filterwarnings("ignore::dichroma.DichromaWarning")  # outside pytest.warns: synth's own
@pytest.mark.slow
def test_angles_that_look_like_radians_warn_once(tmp_path):
    """Light positions within ±1.6 over more than a degree: most likely radians. The
    estimate goes on; the console script says so on one ``warning:`` line, once."""
    meas = tmp_path / "m.nc"
    c = synth.curves(np.linspace(-1.5, 1.5, 61), size=(2, 3), seed=1)
    with pytest.warns(dichroma.DichromaWarning, match="were radians given"):
        dichroma.fit(c.reflection, np.linspace(-1.5, 1.5, 61), normal_tilt=0.0, method="li2007")
    for written in (1.5708, 1.6):  # π/2 rounded as a manifest would hold it
        with pytest.warns(dichroma.DichromaWarning, match="were radians given"):
            dichroma.fit(c.reflection, np.linspace(-written, written, 61), normal_tilt=0.0, method="li2007")
    assert CliRunner().invoke(app, ["synth", str(meas), "--incidence", "-1.5:1.5:0.05"]).exit_code == 0
    result = subprocess.run(
        [sys.executable, "-m", "dichroma.cli", "estimate", str(meas), "-o", str(tmp_path / "p.nc")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines == [
        "warning: the light positions span only -1.5 to 1.5; they are in degrees (SPEC §0): were radians given?"
    ], result.stderr
    streamed = subprocess.run(
        [sys.executable, "-m", "dichroma.cli", "estimate", str(meas), "-o", str(tmp_path / "p.zarr")],
        capture_output=True,
        text=True,
    )  # many blocks, one line
    assert streamed.returncode == 0 and [line for line in streamed.stderr.splitlines() if line.strip()] == lines


@pytest.mark.slow
def test_the_joint_note_counts_bands_left_out(run, tmp_path):
    meas = tmp_path / "m.nc"
    assert run("synth", meas, *SMALL).exit_code == 0
    ds = dichroma.open_measurement(meas).load()
    ds["reflection"][dict(line=1, pixel=2, wavelength=2, incidence=7)] = np.nan
    ds["reflection"][dict(line=1, pixel=2, wavelength=3, incidence=9)] = np.nan
    dichroma.save_dataset(ds, tmp_path / "nan.nc")
    result = run("estimate", tmp_path / "nan.nc", "-o", tmp_path / "p.nc", "--method", "censored", "--joint")
    assert result.exit_code == 0, result.output
    text = " ".join(result.stdout.split())
    assert "note: 2 bands of 1 points hold NaN or ±inf samples" in text
    assert "left out of those points' joint fits" in text
    assert "the first at line 1, pixel 2, wavelength 600 nm" in text and "were not fitted" not in text
    result = run("estimate", tmp_path / "nan.nc", "-o", tmp_path / "q.nc")
    assert "note: 2 curves hold NaN or ±inf samples" in " ".join(result.stdout.split())
    assert "the first at line 1, pixel 2, wavelength 600 nm" in " ".join(result.stdout.split())


def test_absent_chunks_are_noted(run, tmp_path):
    ds, _ = measurement(shape=(3, 2), wavelengths=[500.0, 600.0])
    path = tmp_path / "m.zarr"
    dichroma.save_dataset(ds.chunk({"line": 1}), path)
    chunks = sorted(p for p in (path / "reflection").rglob("*") if p.is_file() and p.name != "zarr.json")
    chunks[0].unlink()
    result = run("estimate", path, "-o", tmp_path / "p.nc")
    assert result.exit_code == 0, result.output
    text = " ".join(result.stdout.split())
    assert "note: 4 curves hold NaN or ±inf samples" in text
    assert "the first at line 0, pixel 0, wavelength 500 nm" in text
    assert f"note: 1 of the 3 chunks of 'reflection' are absent from {path}" in text


@pytest.mark.slow
def test_a_report_of_parameters_from_another_file_warns(run, tmp_path):
    for name in ("a.nc", "b.nc"):
        assert run("synth", tmp_path / name, *SMALL).exit_code == 0
    assert run("estimate", tmp_path / "a.nc", "-o", tmp_path / "pa.nc").exit_code == 0
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "dichroma.cli",
            "report",
            str(tmp_path / "b.nc"),
            str(tmp_path / "pa.nc"),
            "-o",
            str(tmp_path / "r.html"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert (
        f"warning: {tmp_path / 'pa.nc'} was estimated from {tmp_path / 'a.nc'}, not from {tmp_path / 'b.nc'}"
        in " ".join(result.stderr.split())
    )


@pytest.mark.parametrize("name", ["[/]r.nc", "[link=javascript:alert(1)]x[/link].nc", ":x:.nc", "[bold]b.nc"])
def test_output_names_with_markup_are_printed_literally(run, tmp_path, name):
    """Names are the user's text: rich's markup and emoji codes are not interpreted (issue 18)."""
    out = tmp_path / name
    result = run("synth", out, *SMALL)
    assert result.exit_code == 0, result.output
    assert out.is_file()
    assert f"wrote {out}" in result.output


def test_an_error_about_a_name_with_markup_is_printed_literally(run, tmp_path):
    missing = tmp_path / "[red]gone[/red]:x:.nc"
    result = run("estimate", missing, "-o", tmp_path / "p.nc")
    assert result.exit_code == 2
    assert str(missing) in result.output and result.output.startswith("error: ")


def test_the_echo_of_a_failed_netcdf_open_is_dropped_and_other_faults_kept(tmp_path, capfd, monkeypatch):
    """h5netcdf's File raises again when collected after a failed open (already reported as an
    error: line): that echo is dropped; an unraisable exception of anything else is reported as
    Python does."""
    import gc
    import sys

    import h5netcdf

    from dichroma.cli import _quiet_unraisable

    monkeypatch.setattr(sys, "unraisablehook", _quiet_unraisable)
    damaged = tmp_path / "m.nc"
    with h5netcdf.File(damaged, "w") as f:
        f.dimensions = {"x": 3}
        f.create_variable("x", ("x",), "f8")[:] = [1, 2, 3]
    data = bytearray(damaged.read_bytes())
    data[100:140] = bytes(40)  # the superblock's addresses: h5py opens, h5netcdf fails half-way
    damaged.write_bytes(bytes(data))
    with pytest.raises(Exception):  # noqa: B017 - what h5py raises on a damaged file varies
        h5netcdf.File(damaged, "r")
    gc.collect()
    assert capfd.readouterr().err == ""

    class Failing:
        def __del__(self):
            raise RuntimeError("a fault of someone else's")

    Failing()
    gc.collect()
    assert "a fault of someone else's" in capfd.readouterr().err


def test_view_and_export_write_their_files(run, files, tmp_path):
    result = run("view", files / "p.nc", "-o", tmp_path / "viewer.html", "--measurement", files / "m.nc")
    assert result.exit_code == 0, result.output
    text = (tmp_path / "viewer.html").read_text()
    assert text.startswith("<!DOCTYPE html>") and "dichroma-data" in text
    for fmt, target, expect in (
        ("gltf", tmp_path / "o.glb", [tmp_path / "o.glb"]),
        ("exr", tmp_path / "maps", [tmp_path / "maps" / "diffuse_reflectance.exr"]),
        ("mitsuba", tmp_path / "scene", [tmp_path / "scene" / n for n in ("scene.xml", "object.ply", "diffuse.exr")]),
    ):
        result = run("export", files / "p.nc", "--format", fmt, "-o", target)
        assert result.exit_code == 0, result.output
        assert all(path.is_file() and path.stat().st_size > 0 for path in expect), fmt
        assert "wrote" in result.output


def test_materials_then_the_report_of_them(run, tmp_path):
    from tests.test_viewer import parameters

    params = parameters(lines=12, pixels=6)
    meas, _ = measurement(
        shape=(12, 6),
        wavelengths=params["wavelength"].values,
        rd=params["diffuse_reflectance"].values,
        rs=2.0,
        sigma=5.0,
        noise=0.02,
        seed=0,
    )
    dichroma.save_dataset(meas, tmp_path / "m.nc")
    result = run("estimate", tmp_path / "m.nc", "-o", tmp_path / "p.nc", "--method", "nonlinear")
    assert result.exit_code == 0, result.output
    result = run(
        "materials",
        tmp_path / "p.nc",
        "--measurement",
        tmp_path / "m.nc",
        "-o",
        tmp_path / "mat.nc",
        "--library",
        "BabelColor Average",
    )
    assert result.exit_code == 0, result.output
    assert "2 materials" in result.output and "dark skin" in result.output and "pooled" in result.output
    result = run(
        "report", tmp_path / "m.nc", tmp_path / "p.nc", "-o", tmp_path / "r.html", "--materials", tmp_path / "mat.nc"
    )
    assert result.exit_code == 0, result.output
    text = (tmp_path / "r.html").read_text()
    assert "<h2>Materials</h2>" in text and "light skin" in text


def test_synth_offers_only_the_models_it_draws(run, tmp_path):
    from dichroma.synthetic.measurements import GLOSS_MODELS

    result = run("synth", tmp_path / "s.nc", "--model", "auto")
    assert result.exit_code == 2 and not (tmp_path / "s.nc").exists()
    assert all(name in result.output for name in GLOSS_MODELS)


def test_colour_commands_refuse_what_they_cannot_picture(run, tmp_path):
    """An exposure beyond ±100 stops, bands too narrow for colour-science's weighting, a single
    band in the viewer, and a CSV illuminant the viewer was asked for that does not cover the
    bands: one error line each, nothing written."""
    narrow = tmp_path / "narrow.nc"
    assert run("synth", narrow, "--lines", "2", "--pixels", "2", "--wavelengths", "500,502").exit_code == 0
    assert run("estimate", narrow, "-o", tmp_path / "np.nc").exit_code == 0
    result = run("render", tmp_path / "np.nc", "-o", tmp_path / "n.png")
    assert_clean_failure(result, "6 whole nanometres", "500–502")
    assert_clean_failure(run("view", tmp_path / "np.nc", "-o", tmp_path / "n.html"), "6 whole nanometres")
    one = tmp_path / "one.nc"
    assert run("synth", one, "--lines", "2", "--pixels", "2", "--wavelengths", "550").exit_code == 0
    assert run("estimate", one, "-o", tmp_path / "op.nc").exit_code == 0
    assert_clean_failure(run("view", tmp_path / "op.nc", "-o", tmp_path / "o.html"), "at least 2")
    wide = tmp_path / "wide.nc"
    assert run("synth", wide, *SMALL).exit_code == 0
    assert run("estimate", wide, "-o", tmp_path / "wp.nc").exit_code == 0
    for exposure in ("1e6", "2000", "-101"):
        result = run("render", tmp_path / "wp.nc", "-o", tmp_path / "w.png", "--exposure", exposure)
        assert_clean_failure(result, "exposure", "±100")
    csv = tmp_path / "flat.csv"
    csv.write_text("".join(f"{w},1\n" for w in range(450, 651, 10)))
    assert_clean_failure(run("view", tmp_path / "wp.nc", "-o", tmp_path / "w.html", "--illuminant", csv), "450–650")
    assert not any((tmp_path / name).exists() for name in ("n.png", "n.html", "o.html", "w.png", "w.html"))


def test_unknown_model_codes_are_refused(run, tmp_path):
    meas, _ = measurement(shape=(1, 2), wavelengths=[500.0, 600.0])
    params = dichroma.estimate(meas)
    params["model"] = xr.full_like(params["status"], 42)
    params.to_netcdf(tmp_path / "p.nc")
    assert_clean_failure(run("render", tmp_path / "p.nc", "-o", tmp_path / "r.png"), "'model'", "42")


def test_pooling_under_another_model_needs_the_measurement(run, files, tmp_path):
    result = run("materials", files / "p.nc", "-o", tmp_path / "q.nc", "--pool-model", "microfacet")
    assert_clean_failure(result, "--pool-model", "--measurement")
    assert not (tmp_path / "q.nc").exists()


def test_synth_refuses_a_scan_larger_than_memory(run, tmp_path):
    result = run("synth", tmp_path / "s.nc", "--lines", "100000", "--pixels", "100000")
    assert_clean_failure(result, "100000 lines", "memory")
    result = run("synth", tmp_path / "s.nc", "--incidence", "-90:90:0.0001", "--lines", "400", "--pixels", "400")
    assert_clean_failure(result, "light positions", "memory")
    assert not (tmp_path / "s.nc").exists()


def test_experiment_checks_where_it_writes_before_it_runs(run, tmp_path):
    (tmp_path / "afile").write_text("")
    result = run("experiment", "specular", "--draws", "2", "--json", tmp_path / "afile" / "x.json")
    assert_clean_failure(result, "cannot write here")
    assert "Table" not in result.stdout  # refused before the tables


def test_light_positions_that_look_like_radians_warn_in_a_manifest_too():
    """The manifest's check (given the manifest's path, as read_manifest gives it) warns with
    the text the measurement's check gives, so that calibrate says it once."""
    from dichroma.acquisition.manifest import _check_light_positions
    from dichroma.validation import check_incidence

    angles = np.array([-1.5, 0.0, 1.5])
    with pytest.warns(dichroma.DichromaWarning, match="the light positions span only") as manifest:
        _check_light_positions(Path("acquisition.toml"), angles, None)
    with pytest.warns(dichroma.DichromaWarning) as measurement:
        check_incidence(angles)
    assert [str(w.message) for w in manifest] == [str(w.message) for w in measurement]
