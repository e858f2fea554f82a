"""The learner's evaluator: deterministic episodes, and the random baseline on the same ones."""

from services.learner.evaluation import Evaluator
from vtt.agent import SlacAgent
from vtt.config import preset


def test_random_baseline_is_deterministic_and_differs_from_the_policy():
    cfg = preset("cpu", device="cpu", action_dim=4)  # picking: dx, dy, dz, grip
    ev = Evaluator("picking", cfg, episodes=1, seed=3, max_steps=30)
    try:
        first, again = ev.evaluate_random(), ev.evaluate_random()
        assert first["success_rate"] == again["success_rate"] == 0.0
        assert first["mean_return"] == again["mean_return"]
        assert first["mean_length"] == 30
        weights = SlacAgent(cfg).actor_weights()
        policy = ev.evaluate(weights)
        assert policy["mean_return"] == ev.evaluate(weights)["mean_return"]
        assert policy["mean_return"] != first["mean_return"]
    finally:
        ev.close()
