"""``dichroma materials`` (issue 20): segmentation against the simulator's truth, metamers told
apart, names from a spectral library, and gloss pooled over a material's points."""

import numpy as np
import pytest
import xarray as xr

from dichroma.appearance.colorimetry import delta_e2000, spectra_to_lab
from dichroma.errors import InputError
from dichroma.materials import gloss_class, materials, materials_file
from dichroma.materials.library import MATCH_DELTA_E, library_spectra, match
from dichroma.materials.mixture import adjusted_rand_index
from dichroma.materials.pooled import pool
from dichroma.synthetic.measurements import measurement
from dichroma.synthetic.metamers import metamer_spectra

WL = np.arange(380.0, 781.0, 5.0)


def _truth_regions(truth):
    return truth["colour"].transpose("line", "pixel").values * 10 + truth["material"].transpose("line", "pixel").values


def test_adjusted_rand_index_against_a_hand_computed_case():
    # contingency [[2, 1, 0], [0, 1, 2]]: index 2, rows 6, columns 3 of 15 pairs: (2 − 1.2)/(4.5 − 1.2)
    assert adjusted_rand_index([0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2]) == pytest.approx(0.8 / 3.3)
    assert adjusted_rand_index([3, 3, 5, 5], [0, 0, 1, 1]) == 1.0  # the names of the labels do not matter
    assert adjusted_rand_index([0, 1, 2, 3], [0, 0, 0, 0]) == pytest.approx(0.0)


@pytest.mark.slow
def test_the_demo_cylinder_is_segmented_into_its_truth_regions(default_demo):
    _, paths = default_demo
    params = xr.load_dataset(paths["parameters"])
    truth = xr.load_dataset(paths["truth"])
    result = materials(params, xr.open_zarr(paths["measurement"]).load())
    assert adjusted_rand_index(result["label"].values, _truth_regions(truth)) >= 0.95
    # the colours are named as the simulator drew them (ColorChecker N Ohta), each with its gloss
    named = {(str(n), str(g)) for n, g in zip(result["name"].values, result["gloss_class"].values)}
    assert {("red", "matte"), ("red", "gloss"), ("cyan", "satin")} <= named
    glossy = result["gloss_class"].values == "gloss"
    np.testing.assert_allclose(result["specular_reflectance"].values[glossy], 10.0, rtol=2e-3)  # pooled
    np.testing.assert_allclose(result["roughness"].values[glossy], 4.0, rtol=2e-3)


@pytest.fixture(scope="module")
def metamer_scan(tmp_path_factory):
    from dichroma.demo import run

    _, paths = run(tmp_path_factory.mktemp("metamers"), obj="metamers")
    return xr.load_dataset(paths["parameters"]), xr.load_dataset(paths["truth"])


def test_the_metamers_match_under_d65_and_not_under_a():
    spectra = metamer_spectra(WL)
    for i in range(1, 5):
        a, b = spectra[f"metamer {i}a"], spectra[f"metamer {i}b"]
        de = {
            light: float(delta_e2000(spectra_to_lab(a, WL, light), spectra_to_lab(b, WL, light)))
            for light in "D65 A".split()
        }
        assert de["D65"] < 1.0 and de["A"] > 3.0, (i, de)
        assert 0.0 <= b.min() and b.max() <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("use_gloss", [True, False])
def test_every_metameric_pair_is_two_materials(metamer_scan, use_gloss):
    params, truth = metamer_scan
    label = materials(params, use_gloss=use_gloss)["label"].values
    colour = truth["colour"].transpose("line", "pixel").values  # one code per patch
    names = dict(item.split(": ") for item in truth["colour"].attrs["flag_meanings"].split("; "))
    code = {v: int(k) for k, v in names.items()}

    def commonest(patch):
        values, counts = np.unique(label[colour == code[patch]], return_counts=True)
        return values[np.argmax(counts)]

    for i in range(1, 5):
        a, b = commonest(f"metamer {i}a"), commonest(f"metamer {i}b")
        assert a >= 0 and b >= 0 and a != b, i


def test_library_spectra_are_recognised_under_the_scans_noise():
    rng = np.random.default_rng(1)
    names, references = library_spectra("ColorChecker N Ohta", WL)
    noisy = np.repeat(references, 10, axis=0) * (1 + rng.normal(0.0, 0.015, (len(names) * 10, WL.size)))
    found, distance, _, matched, _ = match(noisy, WL)
    assert np.mean([f == t for f, t in zip(found, np.repeat(names, 10))]) >= 0.95
    assert matched.mean() >= 0.95


def test_a_spectrum_not_in_the_library_is_unmatched():
    spectra = metamer_spectra(WL)
    partners = np.stack([spectra[f"metamer {i}b"] for i in range(1, 5)])  # not ColorChecker colours
    bumps = np.stack([0.1 + 0.6 * np.exp(-0.5 * ((WL - c) / 15.0) ** 2) for c in (450.0, 520.0, 610.0)])
    _, distance, _, matched, _ = match(np.vstack([partners, bumps]), WL)
    assert not matched.any()
    assert (distance > MATCH_DELTA_E).all()


def test_a_csv_library(tmp_path):
    csv = tmp_path / "library.csv"
    grey = np.full(WL.size, 0.5)
    ramp = np.linspace(0.1, 0.8, WL.size)
    csv.write_text("wavelength,grey card,ramp\n" + "".join(f"{w:g},{g},{r}\n" for w, g, r in zip(WL, grey, ramp)))
    found, _, _, matched, reference = match(np.stack([ramp * 1.001, grey]), WL, csv)
    assert found == ["ramp", "grey card"] and matched.all()
    np.testing.assert_allclose(reference[0], ramp)
    short = tmp_path / "short.csv"
    short.write_text("wavelength,a\n400,0.1\n500,0.2\n600,0.3\n")
    with pytest.raises(InputError, match="cover"):
        match(grey[None], WL, short)
    with pytest.raises(InputError, match="library"):
        match(grey[None], WL, "no-such-library")


def test_gloss_classes():
    assert gloss_class(0.06, 11.0) == "matte"
    assert gloss_class(0.9, 6.0) == "satin"
    assert gloss_class(10.0, 4.0) == "gloss"
    # a microfacet lobe: its peak F(n, 0°)/(4 m²), m = radians(σ): n = 1.5 and σ = 3° is glossy
    assert gloss_class(np.nan, 3.0, "microfacet", 1.5) == "gloss"
    assert gloss_class(np.nan, 20.0, "microfacet", 1.5) == "matte"


def _points(shape):
    line, pixel = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    return line.ravel(), pixel.ravel()


def test_pooled_gloss_is_unbiased_and_its_error_shrinks_with_the_points():
    rd = np.linspace(0.2, 0.6, 16)
    wl = np.linspace(420.0, 680.0, 16)
    errors, ses = [], {}
    for shape in ((3, 4), (6, 8)):
        for seed in range(4):
            meas, _ = measurement(rd=rd, rs=2.0, sigma=5.0, wavelengths=wl, shape=shape, noise=0.05, seed=seed)
            fitted = pool(meas, *_points(shape))
            errors.append(((fitted["Rs"] - 2.0) / fitted["Rs_sd"], (fitted["sigma"] - 5.0) / fitted["sigma_sd"]))
            ses.setdefault(shape, []).append(fitted["Rs_crb"])
            assert fitted["Rs_sd"] >= fitted["Rs_crb"] and fitted["pixels"] == shape[1]
            assert fitted["chi2_per_dof"] == pytest.approx(1.0, abs=0.05)
    assert np.abs(errors).max() < 4.0  # errors of a few standard errors at most: the SEs are honest
    ratio = np.mean(ses[(3, 4)]) / np.mean(ses[(6, 8)])
    assert ratio == pytest.approx(2.0, rel=0.15)  # four times the points, half the error


def test_pooled_index_of_a_microfacet_material():
    rd = np.linspace(0.2, 0.6, 16)
    wl = np.linspace(420.0, 680.0, 16)
    shape = (6, 8)
    for seed in range(3):
        meas, _ = measurement(
            model="microfacet", rd=rd, rs=1.0, sigma=4.0, n=1.5, wavelengths=wl, shape=shape, noise=0.3, seed=seed
        )
        fitted = pool(meas, *_points(shape), model="microfacet")
        low, high = fitted["n_interval"]
        assert abs(fitted["n"] - 1.5) < 0.02
        assert low < 1.5 < high and high - low < 0.04


def test_the_materials_file_and_its_errors(tmp_path):
    from tests.test_viewer import parameters

    params = parameters(lines=12, pixels=6)
    path = tmp_path / "p.nc"
    params.to_netcdf(path)
    out = materials_file(path, tmp_path / "materials.nc", library="BabelColor Average")
    with xr.open_dataset(out) as ds:
        assert ds["label"].dims == ("line", "pixel") and ds["label"].shape == (12, 6)
        assert ds.sizes["material"] == len(np.unique(ds["label"].values[ds["label"].values >= 0]))
        # the builder's lines 0–5 are the chart's first colour, 6–11 its second (BabelColor's spectra)
        assert set(ds["name"].values) == {"dark skin", "light skin"}
        assert (ds["match_delta_e"].values < 0.5).all()
    with pytest.raises(InputError, match=r"\.nc"):
        materials_file(path, tmp_path / "materials.csv")
    with pytest.raises(InputError, match="no such file"):
        materials_file(path, tmp_path / "m.nc", library=tmp_path / "missing.csv")


def test_a_stain_is_an_outlier_not_a_material_of_its_own():
    from tests.test_viewer import parameters

    params = parameters(lines=36, pixels=6).copy(deep=True)
    stain = 0.05 + 0.02 * np.sin(WL / 30.0)  # a dark, oddly shaped spectrum on two points
    rd = params["diffuse_reflectance"].values
    rd[4, 2], rd[20, 3] = stain, stain * 1.1
    params["diffuse_reflectance"].values[:] = rd
    label = materials(params)["label"].values
    assert label[4, 2] == -1 and label[20, 3] == -1
    assert (label >= 0).sum() == label.size - 2  # every other point has its material


@pytest.mark.slow
def test_the_index_pooled_from_a_scan_with_microfacet_gloss(tmp_path):
    """simulate --gloss-model microfacet, calibrated and estimated by li2007 (no n per point): the
    glossy paper's points pooled under the microfacet lobe give n back."""
    from dichroma.acquisition.calibration import calibrate
    from dichroma.synthetic.captures import MICROFACET_INDEX, simulate

    manifest = simulate(tmp_path / "acq", lines=12, pixels=8, light_step=1.5, gloss_model="microfacet")
    truth = xr.load_dataset(tmp_path / "acq" / "truth.nc")
    assert np.allclose(truth["refractive_index"], MICROFACET_INDEX) and truth.attrs["gloss_model"] == "microfacet"
    meas = calibrate(manifest).load()
    line, pixel = np.nonzero(truth["material"].transpose("line", "pixel").values == 1)
    fitted = pool(meas, line, pixel, model="microfacet")
    low, high = fitted["n_interval"]
    assert abs(fitted["n"] - MICROFACET_INDEX) < 0.02 and low <= MICROFACET_INDEX <= high
    assert fitted["sigma"] == pytest.approx(4.0, abs=0.05)


def test_a_measurement_of_another_scan_is_refused():
    from tests.test_viewer import parameters

    params = parameters(lines=12, pixels=6)
    meas, _ = measurement(shape=(12, 5), wavelengths=params["wavelength"].values)
    with pytest.raises(InputError, match="not of the same scan"):
        materials(params, meas)
    with pytest.raises(InputError, match="--count must be 1 to 24"):
        materials(params, count=1000)


def test_the_pooled_bound_carries_the_reference_levels_errors():
    """Every value of a pixel and band offset and scaled by one draw of the dark and white means'
    errors (δE = u·(E − w) − v·E, shared by the pixel's points): over repeated draws the pooled
    Rs and σ spread as the bound says, which is many times the sensor noise's alone."""
    rd = np.linspace(0.2, 0.6, 8)
    wl = np.linspace(420.0, 680.0, 8)
    shape = (4, 3)  # three pixels: no per-pixel refits, the standard error is the bound
    dark_sd, white_sd, white = 0.002, 0.004, 0.95
    rng = np.random.default_rng(7)
    estimates, bounds, noise_bounds = [], [], []
    for seed in range(60):
        meas, _ = measurement(rd=rd, rs=2.0, sigma=5.0, wavelengths=wl, shape=shape, noise=0.002, seed=seed)
        u = rng.normal(0.0, dark_sd, (1, shape[1], wl.size, 1))
        v = rng.normal(0.0, white_sd, (1, shape[1], wl.size, 1))
        e = meas["reflection"].transpose("line", "pixel", "wavelength", "incidence")
        meas["reflection"] = e + u * (e - white) - v * e
        meas["dark_level_sd"] = (("pixel", "wavelength"), np.full((shape[1], wl.size), dark_sd))
        meas["white_level_sd"] = (("pixel", "wavelength"), np.full((shape[1], wl.size), white_sd))
        meas["white_reflection"] = ("wavelength", np.full(wl.size, white))
        fitted = pool(meas, *_points(shape))
        inflate = max(1.0, np.sqrt(fitted["chi2_per_dof"]))  # SPEC §11's factor, the only one with 3 pixels
        assert fitted["reference_levels"] and fitted["Rs_sd"] == pytest.approx(fitted["Rs_crb"] * inflate)
        estimates.append((fitted["Rs"], fitted["sigma"]))
        bounds.append((fitted["Rs_crb"], fitted["sigma_crb"]))
        noise_bounds.append((fitted["Rs_crb_noise"], fitted["sigma_crb_noise"]))
    spread = np.std(estimates, axis=0, ddof=1)
    bound = np.mean(bounds, axis=0)
    # 60 draws: the SD is known to about ±9 %; the bound must be right within 30 %
    np.testing.assert_allclose(spread / bound, 1.0, atol=0.3)
    # the noise's bound alone would mislead on Rs (a scale error); σ, a shape, is less touched
    assert bound[0] > 10.0 * np.mean(noise_bounds, axis=0)[0]
    bias = np.mean(estimates, axis=0) - (2.0, 5.0)
    assert (np.abs(bias) < 3 * spread / np.sqrt(60)).all(), (bias, spread)


def test_reference_levels_the_pooling_cannot_use_are_refused_by_name():
    from dichroma.validation import check_measurement

    meas, _ = measurement(rd=0.3, rs=2.0, sigma=5.0, wavelengths=np.linspace(420.0, 680.0, 4), shape=(2, 3), noise=0.01)
    level = (("pixel", "wavelength"), np.full((3, 4), 0.001))
    both = meas.assign(white_level_sd=level, dark_level_sd=level)
    with pytest.raises(InputError, match="white_reflection"):
        check_measurement(both)
    with pytest.raises(InputError, match="may not vary over 'line'"):
        per_line = (("line", "pixel", "wavelength"), np.full((2, 3, 4), 0.001))
        check_measurement(both.assign(white_level_sd=per_line, white_reflection=0.99))
    with pytest.raises(InputError, match="wavelength only"):
        check_measurement(both.assign(white_reflection=(("pixel",), np.ones(3))))
    # over wavelength alone, a level broadcasts to every pixel in the pooling
    flat = ("wavelength", np.full(4, 0.001))
    ok = meas.assign(white_level_sd=flat, dark_level_sd=flat, white_reflection=("wavelength", np.ones(4)))
    check_measurement(ok)
    assert pool(ok, *_points((2, 3)))["reference_levels"]


def test_a_material_larger_than_memory_is_pooled_over_points_spread_over_its_pixels():
    from dichroma.materials.pooled import spread_points

    pixel = np.array([0] * 10 + [1] * 2 + [2] * 5)
    chosen = spread_points(pixel, 6)
    assert np.bincount(pixel[chosen]).tolist() == [2, 2, 2] and len(set(chosen)) == 6
    assert np.bincount(pixel[spread_points(pixel, 9)]).tolist() == [4, 2, 3]  # a pixel without more gives way
    np.testing.assert_array_equal(spread_points(pixel, 6), chosen)  # the same points every run

    shape = (6, 4)
    meas, _ = measurement(rd=0.3, rs=2.0, sigma=5.0, wavelengths=np.linspace(420.0, 680.0, 4), shape=shape, noise=0.01)
    per_point = meas.sizes["wavelength"] * meas.sizes["incidence"]
    fitted = pool(meas, *_points(shape), max_samples=8 * per_point)
    assert (fitted["points"], fitted["of_points"], fitted["pixels"]) == (8, 24, 4)
    assert fitted["Rs"] == pytest.approx(2.0, abs=4 * fitted["Rs_sd"])


def test_points_of_two_glosses_pooled_as_one_are_a_poor_fit_and_say_so():
    from dichroma.appearance.material_report import pooled_how
    from dichroma.status import FitStatus

    shape, wl = (4, 3), np.linspace(420.0, 680.0, 4)
    one, _ = measurement(rd=0.3, rs=2.0, sigma=5.0, wavelengths=wl, shape=shape, noise=0.01, seed=1)
    assert pool(one, *_points(shape))["status"] == FitStatus.OK
    rs = np.where(np.arange(shape[1])[None, :] < 1, 2.0, 2.4) * np.ones(shape)  # a glaze thinning along the slit
    two, _ = measurement(rd=0.3, rs=rs, sigma=5.0, wavelengths=wl, shape=shape, noise=0.01, seed=1)
    fitted = pool(two, *_points(shape))
    assert fitted["status"] == FitStatus.POOR_FIT and fitted["chi2_per_dof"] > 1.05
    # three pixels only, yet the standard error holds their spread (0.4 between them), not the bound's
    assert fitted["Rs_sd"] > max(0.05, 50 * fitted["Rs_crb"])
    # one pixel whose gloss varies along its lines: the spread between runs of lines
    one_pixel = (8, 1)
    rs_lines = np.where(np.arange(8)[:, None] < 4, 2.0, 2.4)
    lines, _ = measurement(rd=0.3, rs=rs_lines, sigma=5.0, wavelengths=wl, shape=one_pixel, noise=0.01, seed=1)
    fitted = pool(lines, *_points(one_pixel))
    assert fitted["status"] == FitStatus.POOR_FIT and fitted["Rs_sd"] > 0.05
    row = {"pooled": True, "pooled_status": fitted["status"], "chi2_per_dof": fitted["chi2_per_dof"]}
    assert pooled_how(row).startswith("pooled, POOR_FIT: χ²/dof")
    assert pooled_how({"pooled": True}) == "pooled" and pooled_how({"pooled": False}) == "median of the points"


def test_the_level_sds_come_in_a_pair_and_the_report_refuses_materials_of_other_parameters(tmp_path):
    from tests.test_viewer import parameters

    from dichroma.appearance.report import report_file
    from dichroma.validation import check_measurement, fingerprint

    meas, _ = measurement(rd=0.3, rs=2.0, sigma=5.0, wavelengths=np.linspace(420.0, 680.0, 4), shape=(2, 3))
    half = meas.assign(dark_level_sd=(("pixel", "wavelength"), np.full((3, 4), 0.001)), white_reflection=0.99)
    with pytest.raises(InputError, match="'dark_level_sd' needs 'white_level_sd'"):
        check_measurement(half)

    params = parameters(lines=12, pixels=6)
    first, second = tmp_path / "a.nc", tmp_path / "b.nc"
    params.to_netcdf(first)
    other = params.copy(deep=True)
    other["diffuse_reflectance"].values[0, 0, 0] += 0.01  # one value differs: other parameters
    other.to_netcdf(second)
    mats = materials_file(first, tmp_path / "materials.nc", library="BabelColor Average")
    scan, _ = measurement(rd=0.3, rs=2.0, sigma=5.0, wavelengths=params["wavelength"].values, shape=(12, 6))
    scan.to_netcdf(tmp_path / "scan.nc")
    with xr.open_dataset(mats) as ds:  # the fingerprint of the parameters it was made from
        assert ds.attrs["parameters_fingerprint"] == fingerprint(params["diffuse_reflectance"].values)
    assert fingerprint(other["diffuse_reflectance"].values) != fingerprint(params["diffuse_reflectance"].values)
    with pytest.raises(InputError, match="made from other parameters"):
        report_file(tmp_path / "scan.nc", second, tmp_path / "bad.html", materials=mats)
