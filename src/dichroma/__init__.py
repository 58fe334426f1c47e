"""dichroma: diffuse and specular reflectance parameters from multi-angle
spectral images, after Li (NAIST, 2007), and beyond."""

from ._version import __version__
from .errors import DichromaWarning, InputError
from .li2007.separation import SeparationResult, separate
from .li2007.specular import SpecularResult, fit_specular
from .status import FitStatus

__all__ = [
    "__version__",
    "InputError",
    "DichromaWarning",
    "FitStatus",
    "SeparationResult",
    "SpecularResult",
    "separate",
    "fit_specular",
]

from .estimate import estimate  # noqa: E402
from .fitting.api import FitResult, fit  # noqa: E402
from .io import open_measurement, open_parameters, save_dataset  # noqa: E402

__all__ += ["estimate", "fit", "FitResult", "open_measurement", "open_parameters", "save_dataset"]
