"""The learner service: the library's SLAC learner fed from the replay, its weights published."""

from services.learner.learner import Learner, LearnerConfig
from services.learner.weights_pub import WeightsPublisher

__all__ = ["Learner", "LearnerConfig", "WeightsPublisher"]
