"""Reading and writing dichroma's files (SPEC §9)."""

from .store import check_writable_format, open_measurement, open_parameters, save_dataset

__all__ = ["check_writable_format", "open_measurement", "open_parameters", "save_dataset"]
