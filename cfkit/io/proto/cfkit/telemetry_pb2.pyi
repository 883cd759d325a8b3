import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Telemetry(_message.Message):
    __slots__ = ("timestamp", "connected", "link_quality", "latency", "pings_sent", "pings_lost", "has_state", "x", "y", "z", "yaw", "battery", "supervisor")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    CONNECTED_FIELD_NUMBER: _ClassVar[int]
    LINK_QUALITY_FIELD_NUMBER: _ClassVar[int]
    LATENCY_FIELD_NUMBER: _ClassVar[int]
    PINGS_SENT_FIELD_NUMBER: _ClassVar[int]
    PINGS_LOST_FIELD_NUMBER: _ClassVar[int]
    HAS_STATE_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    YAW_FIELD_NUMBER: _ClassVar[int]
    BATTERY_FIELD_NUMBER: _ClassVar[int]
    SUPERVISOR_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    connected: bool
    link_quality: float
    latency: float
    pings_sent: int
    pings_lost: int
    has_state: bool
    x: float
    y: float
    z: float
    yaw: float
    battery: float
    supervisor: int
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., connected: _Optional[bool] = ..., link_quality: _Optional[float] = ..., latency: _Optional[float] = ..., pings_sent: _Optional[int] = ..., pings_lost: _Optional[int] = ..., has_state: _Optional[bool] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., yaw: _Optional[float] = ..., battery: _Optional[float] = ..., supervisor: _Optional[int] = ...) -> None: ...
