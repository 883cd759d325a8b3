"""`cfkit viz dataset`: frames with their labels and the split statistics, read back from the .rrd."""

import numpy as np
import pytest

from cfkit.cli import main
from cfkit.dataset.format import SPLIT_CODES, open_dataset
from cfkit.errors import ConfigError
from cfkit.viz import dataset as D
from cfkit.viz.blueprint import dataset_blueprint
from cfkit.viz.output import ViewerOutput
from tests.viz.rrd import Rrd


def log_to(directory, out, split=None):
    with ViewerOutput(out, blueprint=dataset_blueprint()) as output:
        stats = D.log_dataset(directory, output.rec, split)
    return stats, Rrd(out)


def test_every_frame_with_its_label_and_the_statistics(dataset_dir, tmp_path):
    dataset = open_dataset(dataset_dir)
    labels = dataset.labels
    stats, rrd = log_to(dataset_dir, tmp_path / "all.rrd")
    n = len(dataset.images)
    assert stats.frames == n == rrd.rows(D.FRAME)
    np.testing.assert_array_equal(rrd.times(D.FRAME, D.TIMELINE_INDEX), np.arange(n))
    np.testing.assert_array_equal(rrd.times(D.FRAME, D.TIMELINE_TIME), np.sort(labels["timestamp"]))
    k = n // 3
    buffer = rrd.column(D.FRAME, "Image:buffer", D.TIMELINE_INDEX)[k]
    np.testing.assert_array_equal(np.array(buffer, np.uint8).reshape(dataset.images.shape[1:]), dataset.images[k])
    points = rrd.column(D.LABEL, "Points2D:positions", D.TIMELINE_INDEX)
    for i, pts in enumerate(points):
        if labels["visible"][i]:
            np.testing.assert_allclose(pts[0], [labels["u"][i], labels["v"][i]], rtol=1e-6)
        else:
            assert pts == []
    np.testing.assert_array_equal(rrd.scalars(f"{D.SERIES}/split", D.TIMELINE_INDEX).ravel(), labels["split"])
    np.testing.assert_array_equal(rrd.scalars(f"{D.SERIES}/led", D.TIMELINE_INDEX).ravel(), labels["led"])
    np.testing.assert_array_equal(rrd.scalars(f"{D.SERIES}/exposure", D.TIMELINE_INDEX).ravel(), labels["exposure"])
    # Browsable by sequence: one entry where each sequence starts.
    starts = np.flatnonzero(np.diff(labels["sequence"], prepend=-1))
    np.testing.assert_array_equal(rrd.times(D.SEQUENCES, D.TIMELINE_INDEX), starts)
    scatter = rrd.static(D.SCATTER, "Points2D:positions")
    assert len(scatter) == int(labels["visible"].sum())
    split_counts = rrd.static(f"{D.HISTOGRAMS}/split", "BarChart:values")[0]["buffer"]
    assert split_counts == [int((labels["split"] == code).sum()) for code in SPLIT_CODES.values()]
    u_counts = rrd.static(f"{D.HISTOGRAMS}/u", "BarChart:values")[0]["buffer"]
    assert sum(u_counts) == int(labels["visible"].sum()) and len(u_counts) == 32
    assert len(rrd.blueprints) == 1


def test_one_split_only(dataset_dir, tmp_path):
    dataset = open_dataset(dataset_dir)
    stats, rrd = log_to(dataset_dir, tmp_path / "q.rrd", "Q")
    q = dataset.indices("Q")
    assert stats.frames == len(q) > 0
    np.testing.assert_array_equal(rrd.times(D.FRAME, D.TIMELINE_INDEX), q)
    assert set(rrd.scalars(f"{D.SERIES}/split", D.TIMELINE_INDEX).ravel()) == {SPLIT_CODES["Q"]}


def test_cli_default_output_and_bad_input(dataset_dir, tmp_path, capsys):
    code = main(["viz", "dataset", str(dataset_dir), "--split", "T_l"])
    _, err = capsys.readouterr()
    assert code == 0, err
    assert (dataset_dir.parent / f"{dataset_dir.name}-T_l.rrd").is_file()
    code = main(["viz", "dataset", str(tmp_path), "--save", str(tmp_path / "x.rrd")])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "not a complete dataset directory" in err
    code = main(["viz", "dataset", str(dataset_dir), "--split", "train"])
    _, err = capsys.readouterr()
    assert code == 2 and "unknown split 'train'" in err
    with pytest.raises(ConfigError):
        D.log_dataset(dataset_dir, None, "nope")
