"""The ``posevox-dataset/1`` format: dataset.json + labels.csv + the files its rows name.

See ``docs/dataset-format.md`` for the layout a user can write with any tool.
"""

from posevox.data.format import (
    FORMAT,
    INFO_FILE,
    LABELS_FILE,
    SPLITS,
    DatasetInfo,
    SampleRecord,
    read_info,
    read_labels,
)
from posevox.data.reader import Dataset
from posevox.data.splits import random_split, split_sizes
from posevox.data.writer import MODES, DatasetWriter, remove_dataset_files

__all__ = [
    "FORMAT",
    "INFO_FILE",
    "LABELS_FILE",
    "MODES",
    "SPLITS",
    "Dataset",
    "DatasetInfo",
    "DatasetWriter",
    "SampleRecord",
    "random_split",
    "read_info",
    "read_labels",
    "remove_dataset_files",
    "split_sizes",
]
