"""`TrackConfig`'s own defaults that are not a field (where a flight without `--out` is recorded), and the tracker
choice."""

from datetime import datetime
from pathlib import Path

import pytest

from cfkit.errors import ConfigError
from cfkit.track.config import TrackConfig, default_out
from cfkit.track.servo import ServoParams
from cfkit.track.tracker import TrackerParams


def test_a_flight_without_out_is_recorded_under_runs_fly_track_named_by_its_start(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = default_out(datetime(2026, 12, 24, 21, 5, 9))
    assert path == Path("runs") / "fly-track" / "20261224-210509.mcap"
    assert (tmp_path / "runs" / "fly-track").is_dir() and not path.exists()


def test_the_tracker_default_is_the_servos_and_a_wrong_name_is_refused():
    config = TrackConfig(target="udp://t", observer="udp://o", camera="tcp://c", mocap="sim://m", out=Path("x.mcap"),
                         model=Path("run"))
    assert (config.tracker == "kalman") == ServoParams().tracker
    assert config.servo_params(184.0, 184.0, 160.0, 160.0).tracker == ServoParams().tracker
    off = TrackConfig(**{**config.__dict__, "tracker": "none"})
    assert off.servo_params(184.0, 184.0, 160.0, 160.0).tracker is False
    with pytest.raises(ConfigError, match="unknown --tracker 'alpha-beta'"):
        TrackConfig(**{**config.__dict__, "tracker": "alpha-beta"})


def test_the_trackers_process_noise_reaches_its_filter_with_the_measured_noise():
    config = TrackConfig(target="udp://t", observer="udp://o", camera="tcp://c", mocap="sim://m", out=Path("x.mcap"),
                         model=Path("run"), tracker="kalman", track_accel_psd=30000.0)
    track = config.servo_params(184.0, 184.0, 160.0, 160.0, meas_noise_px=8.5).track
    assert (track.accel_psd_px2_per_s3, track.meas_noise_px) == (30000.0, 8.5)
    assert TrackConfig(**{**config.__dict__, "track_accel_psd": TrackConfig.track_accel_psd}).servo_params(
        184.0, 184.0, 160.0, 160.0).track == TrackerParams()
    with pytest.raises(ConfigError, match="track_accel_psd must be positive"):
        TrackConfig(**{**config.__dict__, "track_accel_psd": 0.0})
