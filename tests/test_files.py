"""The library behind the thin CLI: estimate_file's checks and runs, summarize's facts,
render's checks, and the one atomic writer (io.store.atomic_write)."""

import os

import numpy as np
import pytest
import xarray as xr

import dichroma
from dichroma import FitStatus, InputError
from dichroma.appearance.render import check_render_options
from dichroma.io.store import atomic_write
from dichroma.io.tables import parse_range, parse_tilts
from dichroma.stream import check_estimate_file, estimate_file
from dichroma.summary import status_counts, summarize, summary_lines
from dichroma.synthetic.experiments import format_cell
from dichroma.synthetic.measurements import measurement


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A measurement of 2 × 3 points and 2 bands (12 curves) on disk."""
    folder = tmp_path_factory.mktemp("files")
    ds, _ = measurement(shape=(2, 3), wavelengths=[500.0, 600.0], seed=1)
    dichroma.save_dataset(ds, folder / "m.nc")
    return folder / "m.nc"


def listing(folder):
    return sorted(os.listdir(folder))


# --------------------------------------------------------------------------- estimate_file


@pytest.mark.parametrize(
    "output, options, message",
    [
        ("m.nc", {}, "would overwrite the measurement"),
        ("p.txt", {}, "unknown file type"),
        ("p.nc", {"workers": 2}, "--workers 2 needs a .zarr output"),
        ("p.nc", {"scheduler": "tcp://x:1"}, "--scheduler needs a .zarr output"),
        ("p.nc", {"memory": "2XB"}, "memory must be a size"),
        ("p.nc", {"memory": "10MB"}, "at least 50MB"),
        ("p.nc", {"model": "microfacet"}, "needs method 'nonlinear' or 'censored'"),
        ("p.nc", {"joint": True}, "joint fits need"),
        ("p.nc", {"fresnel": "foo"}, "'foo'"),
        ("p.nc", {"max_iter": 1}, "max_iter"),
        ("p.zarr", {"floor": 2}, "floor"),
    ],
)
def test_estimate_file_checks_before_any_work(scan, tmp_path, output, options, message):
    """Each wrong option is an InputError naming it, and nothing is written, streamed or not."""
    target = scan.parent / output if output == "m.nc" else tmp_path / output
    before = listing(scan.parent)
    with pytest.raises(InputError, match=message):
        estimate_file(scan, target, **options)
    with pytest.raises(InputError, match=message):
        check_estimate_file(scan, target, **options)
    assert listing(tmp_path) == [] and listing(scan.parent) == before


def test_estimate_file_rejects_an_option_estimate_does_not_take(scan, tmp_path):
    with pytest.raises(TypeError, match="treshold"):
        estimate_file(scan, tmp_path / "p.nc", treshold="mean")
    assert listing(tmp_path) == []


def test_a_scheduler_from_the_environment_is_no_error_in_memory(scan, tmp_path, monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://x:1")
    check_estimate_file(scan, tmp_path / "p.nc", scheduler="tcp://x:1")  # as typer passes it from the env


def test_estimate_file_in_memory_equals_estimate(scan, tmp_path):
    calls = []
    run = estimate_file(scan, tmp_path / "p.nc", threshold="half", progress=lambda n, total: calls.append((n, total)))
    assert run.stream is None and run.curves == 2 * 3 * 2 and run.seconds > 0
    assert calls[0] == (0, 12) and sum(n for n, _ in calls) == 12 and {t for _, t in calls} == {12}
    written = dichroma.open_parameters(tmp_path / "p.nc").load()
    assert written.attrs["source"] == str(scan) and written.attrs["threshold"] == "half"
    direct = dichroma.estimate(dichroma.open_measurement(scan).load(), threshold="half")
    np.testing.assert_array_equal(written["diffuse_reflectance"], direct["diffuse_reflectance"])
    np.testing.assert_array_equal(written["status"], direct["status"])
    assert listing(tmp_path) == ["p.nc"]


def test_estimate_file_streams_a_zarr_output(scan, tmp_path):
    run = estimate_file(scan, tmp_path / "p.zarr", memory="60MB")
    assert run.stream is not None and run.stream.skipped == 0 and run.stream.written == run.stream.blocks >= 1
    assert run.stream.curves == run.curves == 12
    in_memory = dichroma.estimate(dichroma.open_measurement(scan).load())
    np.testing.assert_array_equal(run.params["roughness_point"].values, in_memory["roughness_point"].values)


# --------------------------------------------------------------------------- summarize


def hand_built(joint=False):
    """Parameters of 2 lines × 3 pixels × 2 bands with known statuses and values."""
    status = np.zeros((2, 3, 2), np.int8)
    status[0, 1, 0] = FitStatus.INVALID_INPUT
    status[1, 2, 0] = status[1, 2, 1] = FitStatus.INVALID_INPUT
    status[1, 0, 1] = FitStatus.NO_SPECULAR
    rd = np.arange(12.0).reshape(2, 3, 2)  # median 5.5
    sigma = np.array([[4.0, 8.0, np.nan], [10.0, 12.0, np.nan]])  # median over finite 9
    dims = ("line", "pixel", "wavelength")
    return xr.Dataset(
        {
            "status": (dims, status),
            "diffuse_reflectance": (dims, rd),
            "diffuse_reflectance_sd": (dims, np.full((2, 3, 2), 0.25)),
            "roughness_point": (("line", "pixel"), sigma),
            "specular_reflectance_point": (("line", "pixel"), np.full((2, 3), np.nan)),  # no finite value
        },
        attrs={"joint": int(joint)},
    )


def test_summarize_counts_against_a_hand_built_dataset():
    params = hand_built()
    flagged = xr.Dataset({"reflection": xr.DataArray(np.zeros(1)), "saturated": xr.DataArray(np.zeros(1, bool))})
    summary = summarize(params, flagged, source="scan.nc")
    assert summary.status == {FitStatus.OK: 8, FitStatus.NO_SPECULAR: 1, FitStatus.INVALID_INPUT: 3}
    assert list(summary.status) == sorted(summary.status)  # in code order
    assert summary.invalid == 3 and summary.first_invalid == {"line": "0", "pixel": "1", "wavelength": "0"}
    assert not summary.flat_top and summary.absent_chunks is None
    medians = {m.name: m for m in summary.medians}
    assert set(medians) == {"diffuse_reflectance", "roughness_point"}  # Rs has no finite value
    assert medians["diffuse_reflectance"].value == 5.5 and medians["diffuse_reflectance"].sd == 0.25
    assert medians["roughness_point"].value == 9.0 and medians["roughness_point"].sd is None
    lines = summary_lines(summary)
    assert lines[0] == "status: OK 8, NO_SPECULAR 1, INVALID_INPUT 3"
    assert lines[1] == (
        "note: 3 curves hold NaN or ±inf samples in scan.nc and were not fitted (INVALID_INPUT), "
        "the first at line 0, pixel 1, wavelength 0"
    )
    assert lines[2:] == ["median diffuse_reflectance: 5.5 (median standard error 0.25)", "median roughness_point: 9°"]


def test_summarize_tells_bands_left_out_from_points_lost_with_joint_and_notes_the_flat_top_rule():
    summary = summarize(hand_built(joint=True), xr.Dataset({"reflection": xr.DataArray(np.zeros(1))}), source="s.nc")
    assert summary.joint and summary.invalid == 1 and summary.first_invalid == {"line": "1", "pixel": "2"}
    assert summary.left_out == 1 and summary.left_out_points == 1  # band 0 of point (0, 1)
    assert summary.first_left_out == {"line": "0", "pixel": "1", "wavelength": "0"} and summary.flat_top
    text = "\n".join(summary_lines(summary))
    assert "note: s.nc flags no saturated samples ('saturated')" in text
    assert (
        "note: 1 bands of 1 points hold NaN or ±inf samples in s.nc and were left out of those points' joint fits "
        "(INVALID_INPUT in those bands); the points were fitted on their other bands, the first at line 0, pixel 1, "
        "wavelength 0"
    ) in text
    assert "note: 1 points hold no band without NaN or ±inf samples in s.nc and were not fitted" in text


def test_status_counts_of_the_report_match_the_summary():
    params = hand_built()
    assert status_counts(params) == {FitStatus.OK: 8, FitStatus.NO_SPECULAR: 1, FitStatus.INVALID_INPUT: 3}
    assert sum(status_counts(params).values()) == params["status"].size


def test_summarize_gives_the_width_of_the_interval_of_n():
    params = (
        hand_built()
        .assign(
            refractive_index=(("line", "pixel", "wavelength"), np.full((2, 3, 2), 1.5)),
            refractive_index_interval=(
                ("line", "pixel", "wavelength", "bound"),
                np.stack([np.full((2, 3, 2), 1.4), np.full((2, 3, 2), 1.7)], -1),
            ),
        )
        .assign_coords(bound=["low", "high"])
    )
    summary = summarize(params, xr.Dataset({"reflection": xr.DataArray(0.0)}), source="s.nc")
    assert summary.n_interval_width == pytest.approx(0.3)
    lines = summary_lines(summary)
    assert lines[-2:] == ["median refractive_index: 1.5", "median width of the 95 % interval of n: 0.3"]


# --------------------------------------------------------------------------- atomic_write


def test_atomic_write_leaves_nothing_when_the_callback_raises(tmp_path):
    def half_then_fail(tmp):
        tmp.write_text("half")
        assert tmp.exists() and tmp.parent != tmp_path  # written beside the target, not onto it
        raise RuntimeError("stopped half-way")

    with pytest.raises(RuntimeError, match="half-way"):
        atomic_write(tmp_path / "t.json", half_then_fail)
    assert listing(tmp_path) == []
    (tmp_path / "t.json").write_text("old")
    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "t.json", half_then_fail)
    assert listing(tmp_path) == ["t.json"] and (tmp_path / "t.json").read_text() == "old"


def test_atomic_write_turns_os_errors_into_input_errors(tmp_path):
    def disk_full(tmp):
        tmp.write_text("x")
        raise OSError(28, "No space left on device")

    with pytest.raises(InputError, match=r"t.txt: cannot write \(No space left on device\)"):
        atomic_write(tmp_path / "t.txt", disk_full)
    assert listing(tmp_path) == []
    (tmp_path / "afile").write_text("a file, not a folder")
    with pytest.raises(InputError, match="afile"):
        atomic_write(tmp_path / "afile" / "t.txt", lambda tmp: tmp.write_text("x"))


def test_atomic_write_replaces_a_store_and_never_another_kind(tmp_path):
    store = tmp_path / "s.zarr"
    atomic_write(store, lambda tmp: (tmp.mkdir(), (tmp / "a").write_text("1")))
    atomic_write(store, lambda tmp: (tmp.mkdir(), (tmp / "b").write_text("2")))
    assert listing(store) == ["b"] and listing(tmp_path) == ["s.zarr"]  # swapped whole, the old one gone
    with pytest.raises(InputError, match="s.zarr: is a directory"):
        atomic_write(store, lambda tmp: tmp.write_text("a file where a store is"))
    assert listing(store) == ["b"]
    (tmp_path / "f").write_text("keep")
    with pytest.raises(InputError, match="f: is a file"):
        atomic_write(tmp_path / "f", lambda tmp: tmp.mkdir())
    assert (tmp_path / "f").read_text() == "keep"
    with pytest.raises(InputError, match="f: was not written by dichroma"):
        atomic_write(tmp_path / "f", lambda tmp: tmp.write_bytes(b"\x89PNG\r"), signature=b"\x89PNG\r")
    assert (tmp_path / "f").read_text() == "keep" and listing(tmp_path) == ["f", "s.zarr"]


def test_atomic_write_refuses_a_dataset_of_another_kind_before_any_work(tmp_path, scan):
    calls = []
    with pytest.raises(InputError, match="holds a measurement"):
        atomic_write(scan, calls.append, kind="parameters")
    assert calls == []


# --------------------------------------------------------------------------- render's checks, text options


@pytest.mark.parametrize(
    "options, message",
    [
        ({"output": "x.jpg"}, "x.jpg: pictures are written as .png"),
        ({"light_deg": 200.0}, r"--light-deg must be an angle within \[-180, 180\] degrees, got 200"),
        ({"exposure": float("nan")}, "--exposure must be a finite number"),
        ({"width": 5000}, "--width 5000 is more than 4096 pixels"),
        ({"kind": "rs", "linear": "lin.png"}, "maps .* have none"),
        ({"linear": "u.png"}, "--linear and -o name the same file"),
        ({"kind": "sideways"}, "kind must be one of 'cylinder'"),
        ({"tone": "loud"}, "tone must be one of"),
    ],
)
def test_render_options_are_checked_in_the_library(tmp_path, options, message):
    options = {"output": "u.png", **options}
    output = tmp_path / options.pop("output")
    if "linear" in options:
        options["linear"] = tmp_path / options["linear"]
    with pytest.raises(InputError, match=message):
        check_render_options(output, **options)


def test_text_options():
    np.testing.assert_allclose(parse_range("400:700:100", "wavelengths"), [400.0, 500.0, 600.0, 700.0])
    np.testing.assert_allclose(parse_range("400:650:100", "wavelengths"), [400.0, 500.0, 600.0])
    np.testing.assert_array_equal(parse_range("450,550", "wavelengths"), [450.0, 550.0])
    np.testing.assert_allclose(parse_tilts("-10:10", 5), [-10.0, -5.0, 0.0, 5.0, 10.0])
    with pytest.raises(InputError, match="the range must increase"):
        parse_range("0:10:-1", "incidence")
    with pytest.raises(InputError, match="the range must increase"):
        parse_range("700:400:10", "wavelengths")
    with pytest.raises(InputError, match="--incidence must be START:STOP:STEP"):
        parse_range("0:10", "incidence")
    with pytest.raises(InputError, match="must be finite numbers"):
        parse_range("0:inf:1", "incidence")
    assert [format_cell(v) for v in (3, "x", float("nan"), 12.345, 1.23456, 123456.0)] == [
        "3",
        "x",
        "—",
        "12.35",
        "1.235",
        "1.23e+05",
    ]
