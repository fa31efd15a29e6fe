from protos.sosmarl.v1 import array_pb2 as _array_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Empty(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class EnvRef(_message.Message):
    __slots__ = ("env_id",)
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    def __init__(self, env_id: _Optional[str] = ...) -> None: ...

class CreateRequest(_message.Message):
    __slots__ = ("scenario", "ascii_map", "mode", "max_steps", "seed", "n_envs", "map_seed", "obs_boxes", "auto_reset", "overrides", "far_boxes")
    SCENARIO_FIELD_NUMBER: _ClassVar[int]
    ASCII_MAP_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    MAX_STEPS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    N_ENVS_FIELD_NUMBER: _ClassVar[int]
    MAP_SEED_FIELD_NUMBER: _ClassVar[int]
    OBS_BOXES_FIELD_NUMBER: _ClassVar[int]
    AUTO_RESET_FIELD_NUMBER: _ClassVar[int]
    OVERRIDES_FIELD_NUMBER: _ClassVar[int]
    FAR_BOXES_FIELD_NUMBER: _ClassVar[int]
    scenario: str
    ascii_map: str
    mode: str
    max_steps: int
    seed: int
    n_envs: int
    map_seed: int
    obs_boxes: int
    auto_reset: bool
    overrides: _containers.RepeatedScalarFieldContainer[str]
    far_boxes: bool
    def __init__(self, scenario: _Optional[str] = ..., ascii_map: _Optional[str] = ..., mode: _Optional[str] = ..., max_steps: _Optional[int] = ..., seed: _Optional[int] = ..., n_envs: _Optional[int] = ..., map_seed: _Optional[int] = ..., obs_boxes: _Optional[int] = ..., auto_reset: _Optional[bool] = ..., overrides: _Optional[_Iterable[str]] = ..., far_boxes: _Optional[bool] = ...) -> None: ...

class CreateReply(_message.Message):
    __slots__ = ("env_id", "scenario", "mode", "max_steps", "n_envs", "n_agents", "n_boxes", "obs_boxes", "auto_reset", "walls", "goals", "fixed_agents", "fixed_boxes", "potential", "best_push_dir", "initial", "far_boxes")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    SCENARIO_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    MAX_STEPS_FIELD_NUMBER: _ClassVar[int]
    N_ENVS_FIELD_NUMBER: _ClassVar[int]
    N_AGENTS_FIELD_NUMBER: _ClassVar[int]
    N_BOXES_FIELD_NUMBER: _ClassVar[int]
    OBS_BOXES_FIELD_NUMBER: _ClassVar[int]
    AUTO_RESET_FIELD_NUMBER: _ClassVar[int]
    WALLS_FIELD_NUMBER: _ClassVar[int]
    GOALS_FIELD_NUMBER: _ClassVar[int]
    FIXED_AGENTS_FIELD_NUMBER: _ClassVar[int]
    FIXED_BOXES_FIELD_NUMBER: _ClassVar[int]
    POTENTIAL_FIELD_NUMBER: _ClassVar[int]
    BEST_PUSH_DIR_FIELD_NUMBER: _ClassVar[int]
    INITIAL_FIELD_NUMBER: _ClassVar[int]
    FAR_BOXES_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    scenario: str
    mode: str
    max_steps: int
    n_envs: int
    n_agents: int
    n_boxes: int
    obs_boxes: int
    auto_reset: bool
    walls: _array_pb2.Array
    goals: _array_pb2.Array
    fixed_agents: _array_pb2.Array
    fixed_boxes: _array_pb2.Array
    potential: _array_pb2.Array
    best_push_dir: _array_pb2.Array
    initial: StateReply
    far_boxes: bool
    def __init__(self, env_id: _Optional[str] = ..., scenario: _Optional[str] = ..., mode: _Optional[str] = ..., max_steps: _Optional[int] = ..., n_envs: _Optional[int] = ..., n_agents: _Optional[int] = ..., n_boxes: _Optional[int] = ..., obs_boxes: _Optional[int] = ..., auto_reset: _Optional[bool] = ..., walls: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., goals: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., fixed_agents: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., fixed_boxes: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., potential: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., best_push_dir: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., initial: _Optional[_Union[StateReply, _Mapping]] = ..., far_boxes: _Optional[bool] = ...) -> None: ...

class Observation(_message.Message):
    __slots__ = ("grid", "box_mask")
    GRID_FIELD_NUMBER: _ClassVar[int]
    BOX_MASK_FIELD_NUMBER: _ClassVar[int]
    grid: _array_pb2.Array
    box_mask: _array_pb2.Array
    def __init__(self, grid: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., box_mask: _Optional[_Union[_array_pb2.Array, _Mapping]] = ...) -> None: ...

class GlobalState(_message.Message):
    __slots__ = ("agent_pos", "last_action", "box_pos", "delivered", "potential", "height", "width")
    AGENT_POS_FIELD_NUMBER: _ClassVar[int]
    LAST_ACTION_FIELD_NUMBER: _ClassVar[int]
    BOX_POS_FIELD_NUMBER: _ClassVar[int]
    DELIVERED_FIELD_NUMBER: _ClassVar[int]
    POTENTIAL_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    agent_pos: _array_pb2.Array
    last_action: _array_pb2.Array
    box_pos: _array_pb2.Array
    delivered: _array_pb2.Array
    potential: _array_pb2.Array
    height: int
    width: int
    def __init__(self, agent_pos: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., last_action: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., box_pos: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., delivered: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., potential: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., height: _Optional[int] = ..., width: _Optional[int] = ...) -> None: ...

class StateReply(_message.Message):
    __slots__ = ("observation", "state", "steps")
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    observation: Observation
    state: GlobalState
    steps: _array_pb2.Array
    def __init__(self, observation: _Optional[_Union[Observation, _Mapping]] = ..., state: _Optional[_Union[GlobalState, _Mapping]] = ..., steps: _Optional[_Union[_array_pb2.Array, _Mapping]] = ...) -> None: ...

class ResetRequest(_message.Message):
    __slots__ = ("env_id", "seed", "env_ids")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    ENV_IDS_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    seed: int
    env_ids: _array_pb2.Array
    def __init__(self, env_id: _Optional[str] = ..., seed: _Optional[int] = ..., env_ids: _Optional[_Union[_array_pb2.Array, _Mapping]] = ...) -> None: ...

class StepRequest(_message.Message):
    __slots__ = ("env_id", "actions", "observe")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    OBSERVE_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    actions: _array_pb2.Array
    observe: bool
    def __init__(self, env_id: _Optional[str] = ..., actions: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., observe: _Optional[bool] = ...) -> None: ...

class StepReply(_message.Message):
    __slots__ = ("reward", "terminated", "truncated", "success", "reach_rate", "steps", "after", "step_calls")
    REWARD_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    REACH_RATE_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    AFTER_FIELD_NUMBER: _ClassVar[int]
    STEP_CALLS_FIELD_NUMBER: _ClassVar[int]
    reward: _array_pb2.Array
    terminated: _array_pb2.Array
    truncated: _array_pb2.Array
    success: _array_pb2.Array
    reach_rate: _array_pb2.Array
    steps: _array_pb2.Array
    after: StateReply
    step_calls: int
    def __init__(self, reward: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., terminated: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., truncated: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., success: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., reach_rate: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., steps: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., after: _Optional[_Union[StateReply, _Mapping]] = ..., step_calls: _Optional[int] = ...) -> None: ...

class SnapshotRequest(_message.Message):
    __slots__ = ("env_id", "copy")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    COPY_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    copy: int
    def __init__(self, env_id: _Optional[str] = ..., copy: _Optional[int] = ...) -> None: ...

class EnvState(_message.Message):
    __slots__ = ("agent_pos", "box_pos", "delivered", "last_action", "t")
    AGENT_POS_FIELD_NUMBER: _ClassVar[int]
    BOX_POS_FIELD_NUMBER: _ClassVar[int]
    DELIVERED_FIELD_NUMBER: _ClassVar[int]
    LAST_ACTION_FIELD_NUMBER: _ClassVar[int]
    T_FIELD_NUMBER: _ClassVar[int]
    agent_pos: _array_pb2.Array
    box_pos: _array_pb2.Array
    delivered: _array_pb2.Array
    last_action: _array_pb2.Array
    t: int
    def __init__(self, agent_pos: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., box_pos: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., delivered: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., last_action: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., t: _Optional[int] = ...) -> None: ...

class RestoreRequest(_message.Message):
    __slots__ = ("env_id", "copy", "state")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    COPY_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    copy: int
    state: EnvState
    def __init__(self, env_id: _Optional[str] = ..., copy: _Optional[int] = ..., state: _Optional[_Union[EnvState, _Mapping]] = ...) -> None: ...

class BranchRequest(_message.Message):
    __slots__ = ("env_id", "state", "joint_actions")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    JOINT_ACTIONS_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    state: EnvState
    joint_actions: _array_pb2.Array
    def __init__(self, env_id: _Optional[str] = ..., state: _Optional[_Union[EnvState, _Mapping]] = ..., joint_actions: _Optional[_Union[_array_pb2.Array, _Mapping]] = ...) -> None: ...

class BranchReply(_message.Message):
    __slots__ = ("agent_pos", "box_pos", "delivered", "reward")
    AGENT_POS_FIELD_NUMBER: _ClassVar[int]
    BOX_POS_FIELD_NUMBER: _ClassVar[int]
    DELIVERED_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    agent_pos: _array_pb2.Array
    box_pos: _array_pb2.Array
    delivered: _array_pb2.Array
    reward: _array_pb2.Array
    def __init__(self, agent_pos: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., box_pos: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., delivered: _Optional[_Union[_array_pb2.Array, _Mapping]] = ..., reward: _Optional[_Union[_array_pb2.Array, _Mapping]] = ...) -> None: ...
