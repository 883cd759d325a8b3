import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ServoState(_message.Message):
    __slots__ = ("timestamp", "mode", "kind", "err_u", "err_v", "vx", "vy", "vz", "x", "y", "z", "yaw", "prediction_age", "frame_id", "latency", "source", "track_status", "track_outcome", "track_u", "track_v")
    class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        IDLE: _ClassVar[ServoState.Mode]
        TRACK: _ClassVar[ServoState.Mode]
        HOVER: _ClassVar[ServoState.Mode]
        LAND: _ClassVar[ServoState.Mode]
        LANDED: _ClassVar[ServoState.Mode]
    IDLE: ServoState.Mode
    TRACK: ServoState.Mode
    HOVER: ServoState.Mode
    LAND: ServoState.Mode
    LANDED: ServoState.Mode
    class Kind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        NONE: _ClassVar[ServoState.Kind]
        VELOCITY: _ClassVar[ServoState.Kind]
        POSITION: _ClassVar[ServoState.Kind]
        DESCEND: _ClassVar[ServoState.Kind]
        STOP: _ClassVar[ServoState.Kind]
    NONE: ServoState.Kind
    VELOCITY: ServoState.Kind
    POSITION: ServoState.Kind
    DESCEND: ServoState.Kind
    STOP: ServoState.Kind
    class TrackStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        UNTRACKED: _ClassVar[ServoState.TrackStatus]
        NO_TRACK: _ClassVar[ServoState.TrackStatus]
        TENTATIVE: _ClassVar[ServoState.TrackStatus]
        CONFIRMED: _ClassVar[ServoState.TrackStatus]
    UNTRACKED: ServoState.TrackStatus
    NO_TRACK: ServoState.TrackStatus
    TENTATIVE: ServoState.TrackStatus
    CONFIRMED: ServoState.TrackStatus
    class TrackOutcome(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        NO_OUTCOME: _ClassVar[ServoState.TrackOutcome]
        OUTCOME_IDLE: _ClassVar[ServoState.TrackOutcome]
        OUTCOME_ACQUIRING: _ClassVar[ServoState.TrackOutcome]
        OUTCOME_ACCEPTED: _ClassVar[ServoState.TrackOutcome]
        OUTCOME_COASTED: _ClassVar[ServoState.TrackOutcome]
        OUTCOME_REJECTED: _ClassVar[ServoState.TrackOutcome]
        OUTCOME_DROPPED: _ClassVar[ServoState.TrackOutcome]
    NO_OUTCOME: ServoState.TrackOutcome
    OUTCOME_IDLE: ServoState.TrackOutcome
    OUTCOME_ACQUIRING: ServoState.TrackOutcome
    OUTCOME_ACCEPTED: ServoState.TrackOutcome
    OUTCOME_COASTED: ServoState.TrackOutcome
    OUTCOME_REJECTED: ServoState.TrackOutcome
    OUTCOME_DROPPED: ServoState.TrackOutcome
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    ERR_U_FIELD_NUMBER: _ClassVar[int]
    ERR_V_FIELD_NUMBER: _ClassVar[int]
    VX_FIELD_NUMBER: _ClassVar[int]
    VY_FIELD_NUMBER: _ClassVar[int]
    VZ_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    YAW_FIELD_NUMBER: _ClassVar[int]
    PREDICTION_AGE_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    LATENCY_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    TRACK_STATUS_FIELD_NUMBER: _ClassVar[int]
    TRACK_OUTCOME_FIELD_NUMBER: _ClassVar[int]
    TRACK_U_FIELD_NUMBER: _ClassVar[int]
    TRACK_V_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    mode: ServoState.Mode
    kind: ServoState.Kind
    err_u: float
    err_v: float
    vx: float
    vy: float
    vz: float
    x: float
    y: float
    z: float
    yaw: float
    prediction_age: float
    frame_id: int
    latency: float
    source: str
    track_status: ServoState.TrackStatus
    track_outcome: ServoState.TrackOutcome
    track_u: float
    track_v: float
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., mode: _Optional[_Union[ServoState.Mode, str]] = ..., kind: _Optional[_Union[ServoState.Kind, str]] = ..., err_u: _Optional[float] = ..., err_v: _Optional[float] = ..., vx: _Optional[float] = ..., vy: _Optional[float] = ..., vz: _Optional[float] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., yaw: _Optional[float] = ..., prediction_age: _Optional[float] = ..., frame_id: _Optional[int] = ..., latency: _Optional[float] = ..., source: _Optional[str] = ..., track_status: _Optional[_Union[ServoState.TrackStatus, str]] = ..., track_outcome: _Optional[_Union[ServoState.TrackOutcome, str]] = ..., track_u: _Optional[float] = ..., track_v: _Optional[float] = ...) -> None: ...
