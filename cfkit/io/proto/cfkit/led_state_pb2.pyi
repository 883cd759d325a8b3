import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class LedState(_message.Message):
    __slots__ = ("timestamp", "bitmask", "front_left", "front_right", "back_left", "back_right", "shared")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    BITMASK_FIELD_NUMBER: _ClassVar[int]
    FRONT_LEFT_FIELD_NUMBER: _ClassVar[int]
    FRONT_RIGHT_FIELD_NUMBER: _ClassVar[int]
    BACK_LEFT_FIELD_NUMBER: _ClassVar[int]
    BACK_RIGHT_FIELD_NUMBER: _ClassVar[int]
    SHARED_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    bitmask: int
    front_left: bool
    front_right: bool
    back_left: bool
    back_right: bool
    shared: int
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., bitmask: _Optional[int] = ..., front_left: _Optional[bool] = ..., front_right: _Optional[bool] = ..., back_left: _Optional[bool] = ..., back_right: _Optional[bool] = ..., shared: _Optional[int] = ...) -> None: ...
