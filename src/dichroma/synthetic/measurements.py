"""Synthetic reflection curves and measurements from known parameters
(SPEC §7; dissertation Sec. 5.2, 6.1.2, 6.2.2 and Chapter 7).

Noise models, ``noise_model=``:

- ``"uniform"``: additive, independent uniform on ``[−p·P, p·P]`` with ``P``
  the peak of the clean curve (the dissertation's "within ±5 %", ``p = noise``);
- ``"multiplicative"``: each value times ``1 + u``, ``u`` uniform on ``[−p, p]``;
- ``"gaussian"``: additive Gaussian of SD ``noise`` (reflection units).

Clipping at a saturation ceiling flags the clipped samples. ``order="physical"``
adds the noise and then clips (a real sensor); ``order="dissertation"`` clips
the clean curve and then adds noise, flagging what the generator clipped (the
order behind Tables 6.1–6.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from .._version import __version__
from ..errors import InputError
from ..models.reflection import dichromatic, microfacet
from ..validation import check_choice, check_incidence, check_tilt_range

#: The lobes synthetic curves and measurements are drawn with (``synth --model``, ``simulate --gloss-model``).
GLOSS_MODELS = ("torrance-sparrow", "microfacet")

NOISE_MODELS = ("uniform", "multiplicative", "gaussian")
ORDERS = ("physical", "dissertation")
#: The dissertation's light positions: −90° … 90° every 0.75° (241 samples).
DISSERTATION_INCIDENCE = np.linspace(-90.0, 90.0, 241)
#: Wavelengths of a synthetic measurement unless given: 400–700 nm every 10 nm.
DEFAULT_WAVELENGTHS = np.arange(400.0, 701.0, 10.0)


@dataclass(frozen=True)
class SyntheticCurves:
    """Curves ``(..., J)`` with their clean version, saturation flags and the
    noise actually added.

    ``noise_sd`` is the SD of the drawn noise over each curve (...), the
    quantity the dissertation passes to its exclusion rule.
    """

    reflection: np.ndarray
    clean: np.ndarray
    saturated: np.ndarray
    noise: np.ndarray
    noise_sd: np.ndarray


def draw_noise(clean, level, noise_model, rng):
    """Noise of the chosen model for clean curves ``(..., J)`` (module docstring)."""
    check_choice("noise_model", noise_model, NOISE_MODELS)
    if level < 0:
        raise InputError(f"noise must be non-negative, got {level}")
    if noise_model == "uniform":
        peak = clean.max(axis=-1, keepdims=True)
        return rng.uniform(-1.0, 1.0, clean.shape) * level * peak
    if noise_model == "multiplicative":
        return clean * rng.uniform(-level, level, clean.shape)
    return rng.normal(0.0, level, clean.shape) if level > 0 else np.zeros(clean.shape)


def degrade(clean, *, noise=0.0, noise_model="uniform", saturation=None, ceiling=None, order="physical", seed=None):
    """Add noise to clean curves and clip them at a saturation ceiling.

    Parameters
    ----------
    clean : ndarray (..., J)
    noise : float
        Level of the noise model (fraction of the peak, fraction of the value,
        or SD); 0 for none.
    saturation : float in [0, 1), optional
        Saturation level L: each curve is clipped at ``(1 − L)`` times its largest clean value.
    ceiling : float or array_like broadcastable to ``(..., 1)``, optional
        An absolute ceiling instead of ``saturation``.
    order : {"physical", "dissertation"}
    seed : int or numpy Generator, optional
    """
    check_choice("order", order, ORDERS)
    if saturation is not None and ceiling is not None:
        raise InputError("give either saturation (a level) or ceiling (a value), not both")
    if saturation is not None:
        if not 0 <= saturation < 1:
            raise InputError(f"saturation is a level in [0, 1), got {saturation}")
        # Level 0 is the unsaturated curve: no ceiling at all, rather than one at its peak.
        ceiling = None if saturation == 0 else (1.0 - saturation) * np.max(clean, axis=-1, keepdims=True)
    clean = np.asarray(clean, dtype=float)
    rng = np.random.default_rng(seed)
    drawn = draw_noise(clean, noise, noise_model, rng)
    limit = np.inf if ceiling is None else ceiling
    if order == "physical":
        noisy = clean + drawn
        saturated = noisy >= limit
        values = np.minimum(noisy, limit)
    else:
        saturated = clean >= limit
        values = np.minimum(clean, limit) + drawn
    return SyntheticCurves(values, clean, saturated, drawn, drawn.std(axis=-1))


def curves(
    incidence=DISSERTATION_INCIDENCE,
    rd=100.0,
    rs=155.0,
    sigma=10.0,
    *,
    normal_tilt=0.0,
    n=None,
    size=(),
    noise=0.0,
    noise_model="uniform",
    saturation=None,
    ceiling=None,
    order="physical",
    seed=None,
    model="torrance-sparrow",
) -> SyntheticCurves:
    """Dichromatic curves (Eq. 5.1) of known parameters, degraded as asked.

    The defaults are the dissertation's Sec. 5.2 curve (``Rd, Rs, σ = 100, 155, 10``
    over −90°…90° every 0.75°). ``size`` prepends independent draws: the result
    has shape ``size + broadcast(rd, rs, sigma, normal_tilt).shape + (J,)``.
    ``n`` switches on ``F(n, θi)`` (SPEC §2); see :func:`degrade` for the rest.

    ``model="microfacet"`` draws ``Rd cos θi`` plus the calibrated microfacet
    lobe of :func:`dichroma.models.microfacet` with ``m = radians(σ)``, the given
    ``n`` (required) and ``rs`` as a factor (1 is the physical lobe).
    """
    incidence = check_incidence(incidence)
    check_choice("model", model, GLOSS_MODELS)
    _check_parameters(rd=rd, rs=rs, sigma=sigma, n=n, noise=noise)
    if model == "microfacet":
        if n is None:
            raise InputError("model='microfacet' needs a refractive index n")
        diffuse = dichromatic(incidence, rd, 0.0, sigma, normal_tilt=normal_tilt)
        clean = diffuse + microfacet(incidence, np.radians(sigma), n, normal_tilt=normal_tilt, scale=rs)
    else:
        clean = dichromatic(incidence, rd, rs, sigma, normal_tilt=normal_tilt, n=n)
    size = tuple(int(s) for s in np.atleast_1d(size)) if np.size(size) else ()
    clean = np.broadcast_to(clean, size + clean.shape)
    return degrade(
        clean, noise=noise, noise_model=noise_model, saturation=saturation, ceiling=ceiling, order=order, seed=seed
    )


def measurement(
    *,
    rd=100.0,
    rs=155.0,
    sigma=10.0,
    wavelengths=DEFAULT_WAVELENGTHS,
    incidence=DISSERTATION_INCIDENCE,
    shape=(4, 5),
    normal_tilt=0.0,
    n=None,
    noise=0.0,
    noise_model="uniform",
    saturation=None,
    seed=None,
    model="torrance-sparrow",
):
    """A measurement dataset (SPEC §9) and its true parameters.

    Parameters
    ----------
    rd : float or array_like (W,) or (*shape, W)
        Diffuse reflectance per wavelength (or per point and wavelength).
    rs, sigma, n : float or array_like (*shape)
        Specular reflectance, roughness (degrees) and refractive index per point
        (dielectric: the same at every wavelength). ``n=None``: F = 1.
    wavelengths : array_like (W,)
        nm, increasing.
    incidence : array_like (J,)
        Light positions, degrees.
    shape : tuple
        Spatial shape ``(line, pixel)``.
    normal_tilt : float or array_like (*shape)
        τ in degrees, stored as the ``normal_tilt`` coordinate.
    noise, noise_model, saturation, seed
        As :func:`degrade`, physical order; one ceiling for the whole scan,
        ``(1 − L)`` times its brightest clean value.
    model : {"torrance-sparrow", "microfacet"}
        As :func:`curves`: under ``"microfacet"`` the lobe is the calibrated one
        of :func:`dichroma.models.microfacet` with ``m = radians(σ)``, ``rs`` a
        factor on it (1: physical), and ``n`` required; the truth then holds
        ``specular_reflectance = rs·F(n, 0°)`` and ``beckmann_m``.

    Returns
    -------
    measurement, truth : xarray.Dataset
        ``measurement`` holds ``reflection``, ``saturated`` and ``noise_sd``;
        ``truth`` the parameters with the parameters file's names.
    """
    _check_parameters(rd=rd, rs=rs, sigma=sigma, n=n, noise=noise)
    wavelengths = np.asarray(wavelengths, dtype=float)
    if wavelengths.ndim != 1 or not (np.diff(wavelengths) > 0).all():
        raise InputError("wavelengths must be a 1-D increasing array (nm)")
    incidence = check_incidence(incidence)
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 or min(shape) < 1:
        raise InputError(f"shape must be (lines, pixels) with both at least 1, got {shape}")
    spatial = shape
    from ..io.memory import check_memory

    # the clean and noisy values, the flags and the model's temporaries: about 6 float64 a sample
    samples = shape[0] * shape[1] * wavelengths.size * incidence.size
    check_memory(
        48 * samples,
        "the simulated measurement",
        f"{shape[0]} lines × {shape[1]} pixels × {wavelengths.size} wavelengths × {incidence.size} light positions",
        "simulate fewer lines, pixels, wavelengths or light positions",
    )
    point = lambda a, name: _broadcast(a, spatial, name)  # noqa: E731
    rd_full = _broadcast(rd, spatial + wavelengths.shape, "rd")
    rs_p, sigma_p, tilt_p = point(rs, "rs"), point(sigma, "sigma"), point(normal_tilt, "normal_tilt")
    check_tilt_range("normal_tilt", tilt_p)
    n_p = None if n is None else point(n, "n")
    per_wl = lambda a: a[..., np.newaxis] * np.ones(wavelengths.shape)  # noqa: E731
    check_choice("model", model, GLOSS_MODELS)
    if model == "microfacet":
        if n_p is None:
            raise InputError("model='microfacet' needs a refractive index n")
        clean = dichromatic(incidence, rd_full, 0.0, 1.0, normal_tilt=per_wl(tilt_p)) + microfacet(
            incidence, np.radians(per_wl(sigma_p)), per_wl(n_p), normal_tilt=per_wl(tilt_p), scale=per_wl(rs_p)
        )
    else:
        clean = dichromatic(
            incidence,
            rd_full,
            per_wl(rs_p),
            per_wl(sigma_p),
            normal_tilt=per_wl(tilt_p),
            n=None if n_p is None else per_wl(n_p),
        )
    ds = measurement_dataset(
        clean, wavelengths, incidence, tilt_p, noise=noise, noise_model=noise_model, saturation=saturation, seed=seed,
        title="dichroma synthetic measurement",
        attrs={"model": model},
    )  # fmt: skip
    coords = {name: ds[name].variable for name in ("line", "pixel", "wavelength", "normal_tilt")}
    per_point = ("line", "pixel", "wavelength")
    truth_vars = {
        "diffuse_reflectance": (per_point, rd_full),
        "specular_reflectance": (per_point, per_wl(rs_p)),
        "roughness": (per_point, per_wl(sigma_p)),
        "refractive_index": (per_point, np.full(rd_full.shape, np.nan) if n_p is None else per_wl(n_p)),
        "status": (per_point, np.zeros(rd_full.shape, dtype=np.int8)),
        "specular_reflectance_point": (("line", "pixel"), rs_p),
        "roughness_point": (("line", "pixel"), sigma_p),
    }
    if model == "microfacet":
        from ..models.reflection import fresnel

        f0 = rs_p * fresnel(n_p, 0.0)
        truth_vars.update(
            specular_reflectance=(per_point, per_wl(f0)),
            specular_reflectance_point=(("line", "pixel"), f0),
            beckmann_m=(per_point, np.radians(per_wl(sigma_p))),
            refractive_index_point=(("line", "pixel"), n_p),
        )
    truth = xr.Dataset(truth_vars, coords=coords, attrs={"title": "dichroma synthetic truth"})
    return ds, truth


def measurement_dataset(clean, wavelengths, incidence, tilt, *, noise, noise_model, saturation, seed, title, attrs):
    """The measurement (SPEC §9) of clean curves ``(line, pixel, wavelength, incidence)``:
    degraded by :func:`degrade` in the physical order, one ceiling for the whole scan at
    ``(1 − saturation)`` times its brightest clean value; ``attrs`` follow the file's own."""
    if saturation is not None and not 0 <= saturation < 1:
        raise InputError(f"saturation is a level in [0, 1), got {saturation}")
    ceiling = None if not saturation else (1.0 - saturation) * float(clean.max())
    data = degrade(clean, noise=noise, noise_model=noise_model, ceiling=ceiling, seed=seed)
    dims = ("line", "pixel", "wavelength", "incidence")
    lines, pixels = clean.shape[:2]
    coords = {
        "line": np.arange(lines),
        "pixel": np.arange(pixels),
        "wavelength": ("wavelength", wavelengths, {"units": "nm"}),
        "incidence": ("incidence", incidence, {"units": "degree", "long_name": "light position"}),
        "normal_tilt": (("line", "pixel"), tilt, {"units": "degree"}),
    }
    sd = _nominal_sd(clean, noise, noise_model)
    return xr.Dataset(
        {
            "reflection": (dims, data.reflection.astype(np.float32), {"long_name": "calibrated reflection value"}),
            "saturated": (dims, data.saturated),
            "noise_sd": ("wavelength", sd, {"long_name": "sensor noise SD in reflection units"}),
        },
        coords=coords,
        attrs={
            "title": title,
            "software": f"dichroma {__version__}",
            "noise_model": noise_model,
            "noise": float(noise),
            "saturation": "none" if saturation is None else float(saturation),
            "seed": "none" if seed is None else str(seed),
            **attrs,
        },
    )


def _check_parameters(*, rd, rs, sigma, n, noise):
    """Physical ranges of the true parameters: finite, Rd, Rs ≥ 0, σ > 0, n > 1 (the index of
    a surface seen from air, as the fits take it)."""
    for name, value, low, strict in (
        ("rd", rd, 0.0, False),
        ("rs", rs, 0.0, False),
        ("sigma", sigma, 0.0, True),
        ("n", n, 1.0, True),
        ("noise", noise, 0.0, False),
    ):
        if value is None:
            continue
        value = np.asarray(value, dtype=float)
        ok = np.isfinite(value).all() and ((value > low).all() if strict else (value >= low).all())
        if not ok:
            relation = ">" if strict else ">="
            raise InputError(f"{name} must be finite and {relation} {low:g}; got {value.ravel()[:3].tolist()}")


def _broadcast(value, shape, name):
    value = np.asarray(value, dtype=float)
    try:
        return np.broadcast_to(value, shape).copy()
    except ValueError:
        raise InputError(f"{name} has shape {value.shape}; expected a scalar or one broadcastable to {shape}") from None


def _nominal_sd(clean, level, noise_model):
    """Per-wavelength noise SD implied by the model (RMS over points)."""
    if level == 0:
        sd = np.zeros(clean.shape[:-1])
    elif noise_model == "uniform":
        sd = level * clean.max(axis=-1) / np.sqrt(3.0)
    elif noise_model == "multiplicative":
        sd = level * np.sqrt((clean**2).mean(axis=-1) / 3.0)
    else:
        sd = np.full(clean.shape[:-1], float(level))
    return np.sqrt((sd.reshape(-1, sd.shape[-1]) ** 2).mean(axis=0))
