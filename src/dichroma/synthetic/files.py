"""Synthetic measurements written to files: of the model's curves, or of a measured material."""

from __future__ import annotations

from ..errors import InputError
from ..io.store import check_writable_format, save_dataset
from .materials import material_measurement
from .measurements import measurement

#: The options of a synthetic measurement that apply to a measured material too.
MATERIAL_OPTIONS = ("incidence", "shape", "normal_tilt", "noise", "noise_model", "saturation", "seed")


def write_measurement(output, *, truth=None, material=None, **parameters):
    """:func:`dichroma.synthetic.measurements.measurement` of ``parameters`` written to
    ``output`` and, given ``truth``, its true parameters there; both targets are checked
    before any work, each write is atomic.

    With ``material`` (an RGL ``*_rgb.bsdf`` file) the measurement is of that measured
    surface (:func:`dichroma.synthetic.materials.material_measurement`): of ``parameters``
    only :data:`MATERIAL_OPTIONS` apply (the model's ``rd``, ``rs``, ``sigma``, ``n``,
    ``model`` and ``wavelengths`` describe no measured surface), and there is no truth.

    Returns
    -------
    (xarray.Dataset, xarray.Dataset or None)
        The measurement and its truth.
    """
    check_writable_format(output, kind="measurement")
    if material is not None and truth is not None:
        raise InputError(f"{truth}: a measured material has no model parameters to write as the truth")
    if truth is not None:
        check_writable_format(truth, kind="truth")
    if material is not None:
        ds = material_measurement(material, **{k: parameters[k] for k in MATERIAL_OPTIONS if k in parameters})
        true = None
    else:
        ds, true = measurement(**parameters)
    save_dataset(ds, output)
    if truth is not None:
        save_dataset(true, truth)
    return ds, true
