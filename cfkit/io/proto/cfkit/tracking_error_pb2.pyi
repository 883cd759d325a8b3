import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class TrackingError(_message.Message):
    __slots__ = ("timestamp", "trajectory_time", "target_x", "target_y", "target_z", "observer_x", "observer_y", "observer_z", "ideal_x", "ideal_y", "ideal_z", "observer_plane_y", "observer_plane_z", "ideal_plane_y", "ideal_plane_z", "error", "error_y", "error_z", "off_plane")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    TRAJECTORY_TIME_FIELD_NUMBER: _ClassVar[int]
    TARGET_X_FIELD_NUMBER: _ClassVar[int]
    TARGET_Y_FIELD_NUMBER: _ClassVar[int]
    TARGET_Z_FIELD_NUMBER: _ClassVar[int]
    OBSERVER_X_FIELD_NUMBER: _ClassVar[int]
    OBSERVER_Y_FIELD_NUMBER: _ClassVar[int]
    OBSERVER_Z_FIELD_NUMBER: _ClassVar[int]
    IDEAL_X_FIELD_NUMBER: _ClassVar[int]
    IDEAL_Y_FIELD_NUMBER: _ClassVar[int]
    IDEAL_Z_FIELD_NUMBER: _ClassVar[int]
    OBSERVER_PLANE_Y_FIELD_NUMBER: _ClassVar[int]
    OBSERVER_PLANE_Z_FIELD_NUMBER: _ClassVar[int]
    IDEAL_PLANE_Y_FIELD_NUMBER: _ClassVar[int]
    IDEAL_PLANE_Z_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    ERROR_Y_FIELD_NUMBER: _ClassVar[int]
    ERROR_Z_FIELD_NUMBER: _ClassVar[int]
    OFF_PLANE_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    trajectory_time: float
    target_x: float
    target_y: float
    target_z: float
    observer_x: float
    observer_y: float
    observer_z: float
    ideal_x: float
    ideal_y: float
    ideal_z: float
    observer_plane_y: float
    observer_plane_z: float
    ideal_plane_y: float
    ideal_plane_z: float
    error: float
    error_y: float
    error_z: float
    off_plane: float
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., trajectory_time: _Optional[float] = ..., target_x: _Optional[float] = ..., target_y: _Optional[float] = ..., target_z: _Optional[float] = ..., observer_x: _Optional[float] = ..., observer_y: _Optional[float] = ..., observer_z: _Optional[float] = ..., ideal_x: _Optional[float] = ..., ideal_y: _Optional[float] = ..., ideal_z: _Optional[float] = ..., observer_plane_y: _Optional[float] = ..., observer_plane_z: _Optional[float] = ..., ideal_plane_y: _Optional[float] = ..., ideal_plane_z: _Optional[float] = ..., error: _Optional[float] = ..., error_y: _Optional[float] = ..., error_z: _Optional[float] = ..., off_plane: _Optional[float] = ...) -> None: ...
