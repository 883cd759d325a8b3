import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Setpoint(_message.Message):
    __slots__ = ("timestamp", "frame_id", "mode", "x", "y", "z", "vx", "vy", "vz", "yaw", "duration")
    class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        MODE_UNSPECIFIED: _ClassVar[Setpoint.Mode]
        POSITION: _ClassVar[Setpoint.Mode]
        VELOCITY: _ClassVar[Setpoint.Mode]
        TAKEOFF: _ClassVar[Setpoint.Mode]
        LAND: _ClassVar[Setpoint.Mode]
        GO_TO: _ClassVar[Setpoint.Mode]
        HOVER: _ClassVar[Setpoint.Mode]
        STOP: _ClassVar[Setpoint.Mode]
    MODE_UNSPECIFIED: Setpoint.Mode
    POSITION: Setpoint.Mode
    VELOCITY: Setpoint.Mode
    TAKEOFF: Setpoint.Mode
    LAND: Setpoint.Mode
    GO_TO: Setpoint.Mode
    HOVER: Setpoint.Mode
    STOP: Setpoint.Mode
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    VX_FIELD_NUMBER: _ClassVar[int]
    VY_FIELD_NUMBER: _ClassVar[int]
    VZ_FIELD_NUMBER: _ClassVar[int]
    YAW_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_id: str
    mode: Setpoint.Mode
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    yaw: float
    duration: float
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_id: _Optional[str] = ..., mode: _Optional[_Union[Setpoint.Mode, str]] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., vx: _Optional[float] = ..., vy: _Optional[float] = ..., vz: _Optional[float] = ..., yaw: _Optional[float] = ..., duration: _Optional[float] = ...) -> None: ...
