"""`TrackConfig`'s own defaults that are not a field: where a flight without `--out` is recorded."""

from datetime import datetime
from pathlib import Path

from cfkit.track.config import default_out


def test_a_flight_without_out_is_recorded_under_runs_fly_track_named_by_its_start(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = default_out(datetime(2026, 12, 24, 21, 5, 9))
    assert path == Path("runs") / "fly-track" / "20261224-210509.mcap"
    assert (tmp_path / "runs" / "fly-track").is_dir() and not path.exists()
