"""dichroma: diffuse and specular reflectance parameters from multi-angle
spectral images, after Li (NAIST, 2007), and beyond."""

from . import config
from ._version import __version__
from .errors import DichromaWarning, InputError
from .estimate import estimate
from .fitting.api import FitResult, fit, fit_specular, separate
from .io import open_measurement, open_parameters, save_dataset
from .li2007.separation import SeparationResult
from .li2007.specular import SpecularResult
from .materials import materials
from .status import FitStatus

__all__ = [
    "__version__",
    "config",
    "InputError",
    "DichromaWarning",
    "FitStatus",
    "SeparationResult",
    "SpecularResult",
    "FitResult",
    "separate",
    "fit_specular",
    "fit",
    "estimate",
    "materials",
    "open_measurement",
    "open_parameters",
    "save_dataset",
]
