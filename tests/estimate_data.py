"""Synthetic measurements shared by the tests of dichroma.estimate."""

import numpy as np

from dichroma.models.reflection import fresnel
from dichroma.synthetic.measurements import measurement

#: Few bands keep the tests quick; Rd varies with λ so a mix-up of wavelengths shows.
WAVELENGTHS = np.arange(400.0, 701.0, 60.0)  # 6 bands
RD = np.linspace(40.0, 100.0, WAVELENGTHS.size)
SHAPE = (2, 3)
TILTS = np.linspace(-10.0, 10.0, SHAPE[1])
PER_WAVELENGTH = (
    "fitted_normal_tilt",
    "model",
    "chi2",
    "dof",
    "diffuse_reflectance",
    "specular_reflectance",
    "roughness",
    "refractive_index",
    "status",
    "rmse",
    "iterations",
)
POINT = ("specular_reflectance_point", "roughness_point")
#: Standard errors written beside the estimates.
PER_WAVELENGTH_SD = ("diffuse_reflectance_sd", "specular_reflectance_sd", "roughness_sd", "fitted_normal_tilt_sd")
POINT_SD = ("specular_reflectance_point_sd", "roughness_point_sd")
#: The dissertation's Fresnel curve (Table 6.3): peak 255 at normal incidence, n = 1.5.
RS_FRESNEL = 255.0 / float(fresnel(1.5, 0.0))


def synth(**kw):
    kw.setdefault("rd", RD)
    kw.setdefault("wavelengths", WAVELENGTHS)
    kw.setdefault("shape", SHAPE)
    return measurement(**kw)


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.abs(a / b - 1.0)
