"""The dataset directory's readers (`cfkit/dataset/format.py`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cfkit.dataset.format import IMAGES_FILE, FrameReader, open_dataset
from cfkit.learn.config import TrainConfig
from cfkit.learn.training_data import training_data


def resident_kib(path: Path) -> int:
    """Resident KiB of this process's mappings of `path` (`/proc/self/smaps`)."""
    total, inside = 0, False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        if line[:1].isdigit() or line[:1] in "abcdef":  # a mapping's header line: address range ... path
            inside = line.endswith(str(path))
        elif inside and line.startswith("Rss:"):
            total += int(line.split()[1])
    return total


def test_the_frame_reader_reads_what_the_memory_map_holds(tiny_dataset):
    dataset = open_dataset(tiny_dataset)
    rows = np.array([5, 0, 17, 3, 3])  # any order, repeats allowed
    reader = FrameReader(dataset.images, rows)
    assert len(reader) == 5 and reader.shape == (5, *dataset.image_size)
    np.testing.assert_array_equal(reader[np.array([0, 2, 4])], dataset.images[[5, 17, 3]])
    np.testing.assert_array_equal(reader[1:3], dataset.images[[0, 17]])
    np.testing.assert_array_equal(reader[2], dataset.images[17])
    in_memory = FrameReader(np.asarray(dataset.images), rows)  # not a memory map: indexed directly
    np.testing.assert_array_equal(in_memory[np.arange(5)], reader[np.arange(5)])


def test_a_runs_frames_are_read_without_mapping_them_into_the_process(tiny_dataset):
    dataset = open_dataset(tiny_dataset)
    data = training_data(dataset, TrainConfig(dataset=str(tiny_dataset), out="unused", strategy="ub"))
    images = tiny_dataset / IMAGES_FILE
    frames = data.images[np.arange(len(data.images))]
    assert frames.shape == (len(data.rows), *dataset.image_size)
    np.testing.assert_array_equal(frames.numpy(), dataset.images[data.rows])  # this maps them: the contrast below
    assert resident_kib(images) >= frames.numel() // 1024  # the memory map's pages, once indexed, stay resident
    dataset = open_dataset(tiny_dataset)
    data = training_data(dataset, TrainConfig(dataset=str(tiny_dataset), out="unused", strategy="ub"))
    before = resident_kib(images)
    for start in range(0, len(data.images), 64):  # an epoch's batches
        data.images[np.arange(start, min(start + 64, len(data.images)))]
    assert resident_kib(images) - before <= 8  # at most the header's page of the fresh map
