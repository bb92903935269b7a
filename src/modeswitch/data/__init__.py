"""Data sets: the episode format, building from the testbed, importing CSV recordings, plots."""

from modeswitch.data.format import (
    FORMAT_VERSION,
    PANDA_CHANNELS,
    PANDA_UNITS,
    Dataset,
    Episode,
    joint_rows,
    load_dataset,
    save_dataset,
)

__all__ = [
    "FORMAT_VERSION",
    "PANDA_CHANNELS",
    "PANDA_UNITS",
    "Dataset",
    "Episode",
    "joint_rows",
    "load_dataset",
    "save_dataset",
]
