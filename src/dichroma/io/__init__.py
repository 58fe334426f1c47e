"""Reading and writing dichroma's files (SPEC §9)."""

from .store import open_measurement, open_parameters, save_dataset

__all__ = ["open_measurement", "open_parameters", "save_dataset"]
