"""Recorded radar runs on disk: the HDF5 run format (`perception.datasets.h5`) and run splits."""

from perception.datasets.h5 import (
    FORMAT,
    FORMAT_VERSION,
    SPLITS,
    TRUTH_DTYPE,
    DatasetError,
    Run,
    iter_runs,
    open_info,
    read_runs,
    split_runs,
    truth_from_states,
    write_runs,
)

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SPLITS",
    "TRUTH_DTYPE",
    "DatasetError",
    "Run",
    "iter_runs",
    "open_info",
    "read_runs",
    "split_runs",
    "truth_from_states",
    "write_runs",
]
