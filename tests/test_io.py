"""dichroma.save_dataset / open_measurement / open_parameters (SPEC §9; DESIGN: atomic writes)."""

import os

import numpy as np
import pytest
import xarray as xr

import dichroma
from dichroma import InputError
from dichroma.synthetic.measurements import measurement

SUFFIXES = [".nc", ".zarr"]


@pytest.fixture(scope="module")
def meas():
    ds, _ = measurement(
        shape=(2, 3),
        wavelengths=np.arange(400.0, 701.0, 100.0),
        rd=[30.0, 50.0, 70.0, 90.0],
        normal_tilt=np.linspace(-5, 5, 3),
        noise=0.01,
        saturation=0.3,
        seed=3,
    )
    assert ds["saturated"].any() and not ds["saturated"].all()
    return ds


@pytest.fixture(scope="module")
def params(meas):
    return dichroma.estimate(meas, fresnel="estimate")


def listing(folder):
    """Every entry of ``folder``, hidden ones included."""
    return sorted(os.listdir(folder))


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_measurement_round_trip(tmp_path, meas, suffix):
    path = tmp_path / f"m{suffix}"
    assert dichroma.save_dataset(meas, path) == path
    assert listing(tmp_path) == [path.name]
    back = dichroma.open_measurement(path)
    assert back["reflection"].dtype == np.float32
    assert back["saturated"].dtype == bool
    assert back["noise_sd"].dtype == np.float64
    assert back["reflection"].dims == meas["reflection"].dims
    assert back.attrs == meas.attrs
    assert set(back.coords) == {"line", "pixel", "wavelength", "incidence", "normal_tilt"}
    xr.testing.assert_identical(back.load(), meas)
    # what comes back is estimated exactly like what went in, and the file is named as the source
    got = dichroma.estimate(back)
    want = dichroma.estimate(meas)
    assert got.attrs.pop("source") == str(path)
    want.attrs.pop("source")
    xr.testing.assert_identical(got, want)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_parameters_round_trip(tmp_path, params, suffix):
    path = tmp_path / f"p{suffix}"
    dichroma.save_dataset(params, path)
    back = dichroma.open_parameters(path).load()
    xr.testing.assert_identical(back, params)
    assert back["status"].dtype == np.int8
    assert back["iterations"].dtype == np.int32
    assert back["status"].attrs["flag_meanings"] == dichroma.FitStatus.describe()
    assert list(back["bound"].values) == ["low", "high"]
    for key in ("method", "threshold", "fresnel", "aggregate"):
        assert back.attrs[key] == params.attrs[key]


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_open_measurement_with_chunks(tmp_path, meas, suffix):
    path = tmp_path / f"m{suffix}"
    dichroma.save_dataset(meas, path)
    lazy = dichroma.open_measurement(path, chunks={"line": 1} if suffix == ".nc" else {})
    assert lazy["reflection"].chunks is not None
    got = dichroma.estimate(lazy).compute()
    want = dichroma.estimate(meas)
    assert got.attrs.pop("source") == str(path)
    want.attrs.pop("source")
    xr.testing.assert_identical(got, want)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_overwrite_existing(tmp_path, meas, suffix):
    path = tmp_path / f"m{suffix}"
    dichroma.save_dataset(meas, path)
    second = meas.assign(reflection=meas["reflection"] * 2).assign_attrs(title="second")
    dichroma.save_dataset(second, path)
    assert listing(tmp_path) == [path.name]  # no temporary or old copy left
    back = dichroma.open_measurement(path).load()
    xr.testing.assert_identical(back, second)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_overwrite_the_file_being_read(tmp_path, meas, suffix):
    """Writing a dataset derived from a lazily opened file back onto that file."""
    path = tmp_path / f"m{suffix}"
    dichroma.save_dataset(meas, path)
    lazy = dichroma.open_measurement(path)
    dichroma.save_dataset(lazy.assign(reflection=lazy["reflection"] + 1), path)
    lazy.close()
    back = dichroma.open_measurement(path).load()
    np.testing.assert_array_equal(back["reflection"].values, meas["reflection"].values + np.float32(1))
    assert listing(tmp_path) == [path.name]


def _unserialisable(ds):
    return ds.assign(junk=("line", np.array([object(), object()], dtype=object)))


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_failed_write_leaves_nothing(tmp_path, meas, suffix):
    path = tmp_path / f"bad{suffix}"
    with pytest.raises((ValueError, TypeError)):
        dichroma.save_dataset(_unserialisable(meas), path)
    assert listing(tmp_path) == []


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_failed_write_keeps_the_old_file(tmp_path, meas, suffix):
    path = tmp_path / f"m{suffix}"
    dichroma.save_dataset(meas, path)
    with pytest.raises((ValueError, TypeError)):
        dichroma.save_dataset(_unserialisable(meas.assign_attrs(title="new")), path)
    assert listing(tmp_path) == [path.name]
    xr.testing.assert_identical(dichroma.open_measurement(path).load(), meas)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_write_interrupted_half_way_leaves_nothing(tmp_path, meas, suffix, monkeypatch):
    """The writer puts data on disk and then fails: neither target nor temporary survives."""
    method = "to_zarr" if suffix == ".zarr" else "to_netcdf"
    original = getattr(xr.Dataset, method)
    written = []

    def half_then_fail(self, target, *args, **kwargs):
        original(self, target, *args, **kwargs)
        written.append(target)
        assert os.path.exists(target)
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, method, half_then_fail)
    old = tmp_path / f"old{suffix}"
    with pytest.raises((OSError, InputError), match="disk full"):
        dichroma.save_dataset(meas, tmp_path / f"m{suffix}")
    assert written and listing(tmp_path) == []
    # an existing target survives an interrupted overwrite
    monkeypatch.setattr(xr.Dataset, method, original)
    dichroma.save_dataset(meas, old)
    monkeypatch.setattr(xr.Dataset, method, half_then_fail)
    with pytest.raises((OSError, InputError), match="disk full"):
        dichroma.save_dataset(meas.assign(reflection=meas["reflection"] * 0), old)
    assert listing(tmp_path) == [old.name]
    monkeypatch.setattr(xr.Dataset, method, original)
    xr.testing.assert_identical(dichroma.open_measurement(old).load(), meas)


def test_unwritable_target_raises_input_error(tmp_path, meas):
    (tmp_path / "afile").write_text("not a folder")
    target = tmp_path / "afile" / "m.nc"
    with pytest.raises(InputError, match="afile"):
        dichroma.save_dataset(meas, target)


# --------------------------------------------------------------------------- errors naming the path


@pytest.mark.parametrize("opener", [dichroma.open_measurement, dichroma.open_parameters])
@pytest.mark.parametrize("name", ["m.txt", "m", "m.nc.gz", "m.h5"])
def test_unknown_suffix(tmp_path, opener, name):
    path = tmp_path / name
    path.write_bytes(b"whatever")
    with pytest.raises(InputError, match="unknown file type") as info:
        opener(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("name", ["m.txt", "m.csv"])
def test_save_unknown_suffix_writes_nothing(tmp_path, meas, name):
    with pytest.raises(InputError, match=r"\.nc.*\.zarr") as info:
        dichroma.save_dataset(meas, tmp_path / name)
    assert str(tmp_path / name) in str(info.value)
    assert listing(tmp_path) == []


def test_save_onto_the_other_kind_says_so_and_keeps_it(tmp_path, meas):
    """A file where a Zarr store would go, a directory where a NetCDF file would, a folder
    that is no Zarr store: an error naming it, before any work, and the thing in the way
    is left as it was (before, a directory was replaced)."""
    store, netcdf, folder = tmp_path / "m.zarr", tmp_path / "m.nc", tmp_path / "photos.zarr"
    store.write_bytes(b"not a store")
    (netcdf / "inside").mkdir(parents=True)
    (folder / "inside").mkdir(parents=True)
    with pytest.raises(InputError, match="photos.zarr: is a directory that is not a Zarr store"):
        dichroma.save_dataset(meas, folder)
    with pytest.raises(InputError, match="m.zarr: is a file, not a Zarr store"):
        dichroma.save_dataset(meas, store)
    with pytest.raises(InputError, match="m.nc: is a directory, not a NetCDF file"):
        dichroma.save_dataset(meas, netcdf)
    from dichroma.stream import estimate_store

    source = tmp_path / "source.zarr"
    dichroma.save_dataset(meas, source)
    with pytest.raises(InputError, match="m.zarr: is a file, not a Zarr store"):
        estimate_store(source, store)
    assert store.read_bytes() == b"not a store" and (netcdf / "inside").is_dir() and (folder / "inside").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.nc", "m.zarr", "photos.zarr", "source.zarr"]
    dichroma.save_dataset(meas, source)  # a store of its own is replaced, as before


@pytest.mark.parametrize("opener", [dichroma.open_measurement, dichroma.open_parameters])
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_missing_file(tmp_path, opener, suffix):
    path = tmp_path / f"nothere{suffix}"
    with pytest.raises(InputError, match="no such file") as info:
        opener(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_parameters_file_is_not_a_measurement(tmp_path, params, suffix):
    path = tmp_path / f"p{suffix}"
    dichroma.save_dataset(params, path)
    with pytest.raises(InputError, match="not a dichroma measurement.*'reflection'") as info:
        dichroma.open_measurement(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_measurement_is_not_a_parameters_file(tmp_path, meas, suffix):
    path = tmp_path / f"m{suffix}"
    dichroma.save_dataset(meas, path)
    with pytest.raises(InputError, match="not a dichroma parameters file: missing diffuse_reflectance") as info:
        dichroma.open_parameters(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("opener", [dichroma.open_measurement, dichroma.open_parameters])
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_random_bytes(tmp_path, opener, suffix):
    path = tmp_path / f"x{suffix}"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(InputError, match="cannot be read") as info:
        opener(path)
    assert str(path) in str(info.value)


def test_empty_folder_named_zarr(tmp_path):
    path = tmp_path / "x.zarr"
    path.mkdir()
    with pytest.raises(InputError, match="cannot be read") as info:
        dichroma.open_measurement(path)
    assert str(path) in str(info.value)


def test_folder_named_nc(tmp_path):
    path = tmp_path / "m.nc"
    path.mkdir()
    with pytest.raises(InputError, match="m.nc: is a folder, not a NetCDF-4 file"):
        dichroma.open_measurement(path)


def test_zarr_group_that_xarray_did_not_write(tmp_path):
    """A valid Zarr store whose arrays name no dimensions is called that, not damaged."""
    import zarr

    path = tmp_path / "x.zarr"
    zarr.open_group(path, mode="w").create_array("a", data=np.zeros(3))
    with pytest.raises(InputError, match="x.zarr: a Zarr store whose arrays name no dimensions, not a dichroma"):
        dichroma.open_measurement(path)


def test_netcdf_that_is_not_a_measurement(tmp_path):
    path = tmp_path / "other.nc"
    xr.Dataset({"temperature": ("x", np.arange(3.0))}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(InputError, match="no variable 'reflection' \\(found temperature\\)") as info:
        dichroma.open_measurement(path)
    assert str(path) in str(info.value)


def test_measurement_with_bad_coordinate_names_the_file(tmp_path, meas):
    path = tmp_path / "m.nc"
    dichroma.save_dataset(meas.assign_coords(incidence=meas["incidence"].values[::-1]), path)
    with pytest.raises(InputError, match="strictly increasing") as info:
        dichroma.open_measurement(path)
    assert str(path) in str(info.value)


def test_saturated_stored_as_integer_flags_is_read_as_bool(tmp_path, meas):
    """NetCDF has no boolean type: a writer other than xarray stores 0/1 flags as integers."""
    path = tmp_path / "m.nc"
    flags = meas.assign(saturated=meas["saturated"].astype(np.uint8))
    flags.to_netcdf(path, engine="h5netcdf")
    back = dichroma.open_measurement(path)
    assert back["saturated"].dtype == bool
    np.testing.assert_array_equal(back["saturated"], meas["saturated"])
    xr.testing.assert_identical(dichroma.estimate(back).drop_attrs(), dichroma.estimate(meas).drop_attrs())


def test_an_output_does_not_replace_a_dataset_of_another_kind(tmp_path, meas, params):
    """Parameters written where a measurement lies (or the other way round) would destroy
    it: refused before any work, naming what is there; the same kind is replaced."""
    from dichroma.stream import estimate_store

    for suffix in SUFFIXES:
        measured, estimated = tmp_path / f"m{suffix}", tmp_path / f"p{suffix}"
        dichroma.save_dataset(meas, measured)
        dichroma.save_dataset(params, estimated)
        with pytest.raises(
            InputError, match=f"m{suffix}: holds a measurement, and writing parameters would replace it"
        ):
            dichroma.save_dataset(params, measured)
        with pytest.raises(
            InputError, match=f"p{suffix}: holds parameters, and writing a measurement would replace it"
        ):
            dichroma.save_dataset(meas, estimated)
        dichroma.save_dataset(meas, measured)  # its own kind: replaced
        xr.testing.assert_identical(dichroma.open_measurement(measured).load(), meas)
    source = tmp_path / "source.zarr"
    dichroma.save_dataset(meas, source)
    with pytest.raises(InputError, match="m.zarr: holds a measurement"):
        estimate_store(source, tmp_path / "m.zarr")


def test_a_truth_file_is_its_own_kind(tmp_path, meas, params):
    """A truth file has the parameters' names: written again over itself, fine; parameters
    written over it, refused (the README's round trip, run twice)."""
    from dichroma.synthetic.measurements import measurement

    _, truth = measurement(shape=(2, 2), wavelengths=[500.0, 600.0])
    path = tmp_path / "t.nc"
    dichroma.save_dataset(truth, path)
    dichroma.save_dataset(truth, path)
    with pytest.raises(InputError, match="t.nc: holds a truth file, and writing parameters would replace it"):
        dichroma.save_dataset(params, path)


def test_integer_flags_with_a_fill_value_are_read_as_bool(tmp_path, meas):
    path = tmp_path / "m.nc"
    flags = meas.assign(saturated=meas["saturated"].astype(np.int8))
    flags["saturated"].encoding.update(_FillValue=-1)
    flags.to_netcdf(path, engine="h5netcdf")
    assert xr.open_dataset(path, engine="h5netcdf")["saturated"].dtype.kind == "f"  # how xarray decodes it
    back = dichroma.open_measurement(path)
    np.testing.assert_array_equal(back["saturated"], meas["saturated"])


def test_absent_chunks_are_counted(tmp_path, meas):
    """Zarr reads an absent chunk as NaN, and leaves out chunks of nothing but NaN: the
    curves there are INVALID_INPUT, and the count of absent chunks tells a copy that
    stopped half-way from NaN in the data."""
    from dichroma.io.store import absent_chunks

    path = tmp_path / "m.zarr"
    dichroma.save_dataset(meas.chunk({"line": 1}), path)
    assert absent_chunks(path) == (0, meas.sizes["line"])
    chunks = sorted(p for p in (path / "reflection").rglob("*") if p.is_file() and p.name != "zarr.json")
    chunks[-1].unlink()
    assert absent_chunks(path) == (1, meas.sizes["line"])
    params = dichroma.estimate(dichroma.open_measurement(path))
    assert (params["status"].isel(line=-1) == dichroma.FitStatus.INVALID_INPUT).all()
    assert not (params["status"].isel(line=0) == dichroma.FitStatus.INVALID_INPUT).any()


@pytest.mark.parametrize("planted", [".{name}.tmp", ".{name}.old", "{name}.tmp", ".{name}"])
def test_writes_do_not_follow_planted_symlinks(tmp_path, planted):
    """A symlink planted beside the output at a predictable name is never written through
    (issue 18): the output goes to a fresh private folder, then is renamed into place."""
    from dichroma.appearance.render import write_bytes

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "x.png"
    (tmp_path / planted.format(name=out.name)).symlink_to(victim)
    write_bytes(out, b"\x89PNG\r\n\x1a\nrest")
    assert victim.read_text() == "precious"
    assert out.read_bytes() == b"\x89PNG\r\n\x1a\nrest" and not out.is_symlink()


def test_temporaries_of_a_killed_write_are_removed_by_the_next(tmp_path, meas):
    """A write killed half-way (SIGKILL) leaves its hidden temporary folder; the next write of
    the same target removes it, and leaves those of running writes and unknown folders alone
    (issue 18)."""
    import socket
    import subprocess
    import sys

    from dichroma.io.store import WRITER

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(gone.stdout)
    host = socket.gethostname()
    out = tmp_path / "m.nc"
    folders = {name: tmp_path / f".m.nc.{name}" for name in ("killed", "running", "other-host", "unknown")}
    for folder in folders.values():
        folder.mkdir()
        (folder / "m.nc").write_bytes(b"half written")
    (folders["killed"] / WRITER).write_text(f"{dead_pid} {host}")
    (folders["running"] / WRITER).write_text(f"{os.getpid()} {host}")
    (folders["other-host"] / WRITER).write_text(f"{dead_pid} elsewhere.example")
    dichroma.save_dataset(meas, out)
    assert not folders["killed"].exists()
    assert all(folders[name].exists() for name in ("running", "other-host", "unknown"))
    assert dichroma.open_measurement(out)["reflection"].shape == meas["reflection"].shape


def _damaged_parameters():
    """Parameters files as another tool might write them, each wrong in one way (issue 18:
    validated against SPEC §9 before work starts), and the words the refusal must hold."""
    return {
        "status not whole": (lambda p: p.assign(status=p["status"].astype(float) + 0.5), "integer status codes"),
        "status unknown": (lambda p: p.assign(status=p["status"] * 0 + 99), "codes no status has: 99"),
        "Rd as text": (lambda p: p.assign(diffuse_reflectance=p["diffuse_reflectance"].astype(str)), "numeric"),
        "roughness negative": (lambda p: p.assign(roughness=-p["roughness"] - 1.0), "must not be negative"),
        "Rs infinite": (lambda p: p.assign(specular_reflectance=p["specular_reflectance"] * np.inf), "infinite"),
        "a stray dim": (lambda p: p.assign(rmse=p["rmse"].expand_dims(extra=2)), "'rmse' has dims ['extra']"),
        "Rd without wavelength": (
            lambda p: p.assign(diffuse_reflectance=p["diffuse_reflectance"].isel(wavelength=0, drop=True)),
            "'diffuse_reflectance' must vary over 'wavelength'",
        ),
    }


@pytest.mark.parametrize("case", list(_damaged_parameters()))
def test_parameters_against_their_schema(tmp_path, params, case):
    damage, words = _damaged_parameters()[case]
    path = tmp_path / "p.nc"
    damage(params.load()).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(InputError) as info:
        dichroma.open_parameters(path)
    assert str(info.value).startswith(f"{path}: ") and words in str(info.value), str(info.value)


def test_parameters_in_any_dim_order_read_with_the_bands_last(tmp_path, params):
    path = tmp_path / "p.nc"
    params.load().transpose(*reversed(params["diffuse_reflectance"].dims), ...).to_netcdf(path, engine="h5netcdf")
    got = dichroma.open_parameters(path)
    assert got["diffuse_reflectance"].dims == ("pixel", "line", "wavelength")  # its spatial order, bands last
    assert got["roughness"].dims == got["status"].dims == got["diffuse_reflectance"].dims
    assert got["refractive_index_interval"].dims == ("pixel", "line", "wavelength", "bound")
    np.testing.assert_array_equal(
        got["diffuse_reflectance"].values, params["diffuse_reflectance"].transpose("pixel", "line", "wavelength").values
    )


def test_pictures_and_reports_refuse_scans_not_over_line_and_pixel(tmp_path, meas, params):
    from dichroma.appearance.render import render_file
    from dichroma.appearance.report import report_file

    extra_m, extra_p = tmp_path / "m.nc", tmp_path / "p.nc"
    meas.load().expand_dims(take=2).to_netcdf(extra_m, engine="h5netcdf")
    params.load().expand_dims(take=2).to_netcdf(extra_p, engine="h5netcdf")
    with pytest.raises(InputError, match=r"p\.nc: pictures map a scan over two spatial dims; its .* take, line, pixel"):
        render_file(extra_p, tmp_path / "x.png")
    with pytest.raises(InputError, match=r"m\.nc: reports map a scan over line and pixel"):
        report_file(extra_m, dichroma.save_dataset(params, tmp_path / "q.nc"), tmp_path / "r.html")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.nc", "p.nc", "q.nc"]
