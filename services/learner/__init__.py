"""The learner service: batch prefetch, SLAC updates, weight publisher, checkpoints, eval."""

from services.learner.checkpoint import find_latest, load_checkpoint, save_checkpoint
from services.learner.curves import CurveLog
from services.learner.learner import Learner, LearnerConfig
from services.learner.weights_pub import WeightsPublisher

__all__ = ["CurveLog", "Learner", "LearnerConfig", "WeightsPublisher", "find_latest",
           "load_checkpoint", "save_checkpoint"]
