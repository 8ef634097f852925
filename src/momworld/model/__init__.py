"""model: scene encoder, MoLWM world model, Future World Memory, candidate scorer, MoFlow, HARF."""

from momworld.model.config import (CandidateInteraction, EncoderConfig, EncoderKind,
                                   FlowConditioning, FlowConfig, MemoryConfig, ModelConfig,
                                   QueryLoss, RefineConfig, ScorerConfig, WorldConfig)
from momworld.model.encoder import SceneEncoder, VectorSceneEncoder
from momworld.model.io import CheckpointError, load_model, load_weights, save_model
from momworld.model.molwm import MoLWM, WorldRollout, WorldState
from momworld.model.planner import MomWorld, MomWorldOutput
from momworld.model.scorer import ScoreOutput, aggregate_score
from momworld.model.streaming import StreamingPlanner, as_observation, load_planner
from momworld.model.validation import ModelInputError
from momworld.model.vocab import load_vocabulary, save_vocabulary

__all__ = [
    "CandidateInteraction", "CheckpointError", "EncoderConfig", "EncoderKind",
    "FlowConditioning", "FlowConfig", "MemoryConfig", "ModelConfig", "ModelInputError",
    "MoLWM", "MomWorld", "MomWorldOutput", "QueryLoss", "RefineConfig", "SceneEncoder",
    "ScoreOutput", "ScorerConfig", "StreamingPlanner", "VectorSceneEncoder", "WorldConfig",
    "WorldRollout", "WorldState", "aggregate_score", "as_observation", "load_model",
    "load_planner", "load_vocabulary", "load_weights", "save_model", "save_vocabulary",
]
