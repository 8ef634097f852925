"""Training: a thin Lightning module around the planner, checkpoints, the train loop CLI glue."""

from momworld.training.config import TrainConfig

__all__ = ["TrainConfig"]
