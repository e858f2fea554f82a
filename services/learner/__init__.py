"""The learner service: `config` (LearnerConfig, light), `learner` (Learner: the library's
SLAC learner fed from the replay) and `weights_pub` (WeightsPublisher). The package imports
none of them, so that `services.learner.config` loads without torch or Zenoh."""
