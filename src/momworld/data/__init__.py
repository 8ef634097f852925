"""Scenes in, samples out: the scene schema, geometry, the SUMO world and the dataset."""

from momworld.data.batch import (
    Batch,
    BatchError,
    EgoStatusIndex,
    FutureAgentIndex,
    FutureEgoIndex,
    MapAttrIndex,
    Observation,
    PlannerInputs,
    PlanningTargets,
    SampleMeta,
    SubScore,
    TrajIndex,
)
from momworld.data.collate import Sample, collate
from momworld.data.config import DataConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.errors import DataError
from momworld.data.presets import HORIZON_PRESETS, data_config
from momworld.data.sampling import DatasetError
from momworld.data.schema import (
    AgentIndex,
    AgentTracks,
    AgentType,
    Command,
    EgoIndex,
    EgoTrack,
    Junction,
    Lane,
    LaneConnector,
    LightState,
    MapData,
    Scene,
    SceneMetadata,
    SchemaError,
    TurnDirection,
)

__all__ = [
    "DataError", "DatasetError", "HORIZON_PRESETS", "MomWorldDataset", "Sample", "collate", "data_config",
    "AgentIndex", "AgentTracks", "AgentType", "Batch", "BatchError", "Command", "DataConfig",
    "EgoIndex", "EgoStatusIndex", "EgoTrack", "FutureAgentIndex", "FutureEgoIndex", "Junction",
    "Lane", "LaneConnector", "LightState", "MapAttrIndex", "MapData", "Observation",
    "PlannerInputs", "PlanningTargets", "SampleMeta", "Scene", "SceneMetadata", "SchemaError", "SubScore",
    "TrajIndex", "TurnDirection",
]
