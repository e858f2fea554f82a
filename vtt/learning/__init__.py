"""Training without a transport: the SLAC learner's schedule (`learner.SlacLearner`), its
evaluation episodes (`evaluation`), checkpoints (`checkpoint`), eval curve (`curves`) and
training log (`train_log`). The learner service (services/learner/) feeds it batches from
the replay and publishes its weights over Zenoh."""
