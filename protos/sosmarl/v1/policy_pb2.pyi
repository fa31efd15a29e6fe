from protos.sosmarl.v1 import array_pb2 as _array_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ActRequest(_message.Message):
    __slots__ = ("grid", "box_mask", "agent_pos", "hidden", "greedy")
    GRID_FIELD_NUMBER: _ClassVar[int]
    BOX_MASK_FIELD_NUMBER: _ClassVar[int]
    AGENT_POS_FIELD_NUMBER: _ClassVar[int]
    HIDDEN_FIELD_NUMBER: _ClassVar[int]
    GREEDY_FIELD_NUMBER: _ClassVar[int]
    grid: _array_pb2.Array
    box_mask: _array_pb2.Array
    agent_pos: _array_pb2.Array
    hidden: _array_pb2.Array
    greedy: bool
    def __init__(self, grid: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., box_mask: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., agent_pos: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., hidden: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., greedy: _Optional[bool] = ...) -> None: ...

class ActReply(_message.Message):
    __slots__ = ("actions", "group_id", "order", "sigma", "hidden", "policy_version")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    GROUP_ID_FIELD_NUMBER: _ClassVar[int]
    ORDER_FIELD_NUMBER: _ClassVar[int]
    SIGMA_FIELD_NUMBER: _ClassVar[int]
    HIDDEN_FIELD_NUMBER: _ClassVar[int]
    POLICY_VERSION_FIELD_NUMBER: _ClassVar[int]
    actions: _array_pb2.Array
    group_id: _array_pb2.Array
    order: _array_pb2.Array
    sigma: _array_pb2.Array
    hidden: _array_pb2.Array
    policy_version: int
    def __init__(self, actions: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., group_id: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., order: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., sigma: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., hidden: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., policy_version: _Optional[int] = ...) -> None: ...

class GetConfigRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class PolicyConfig(_message.Message):
    __slots__ = ("policy_version", "model_config_json", "grouping_config_json", "source", "obs_boxes", "channels", "hidden_size")
    POLICY_VERSION_FIELD_NUMBER: _ClassVar[int]
    MODEL_CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    GROUPING_CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    OBS_BOXES_FIELD_NUMBER: _ClassVar[int]
    CHANNELS_FIELD_NUMBER: _ClassVar[int]
    HIDDEN_SIZE_FIELD_NUMBER: _ClassVar[int]
    policy_version: int
    model_config_json: str
    grouping_config_json: str
    source: str
    obs_boxes: int
    channels: int
    hidden_size: int
    def __init__(self, policy_version: _Optional[int] = ..., model_config_json: _Optional[str] = ..., grouping_config_json: _Optional[str] = ..., source: _Optional[str] = ..., obs_boxes: _Optional[int] = ..., channels: _Optional[int] = ..., hidden_size: _Optional[int] = ...) -> None: ...
