"""What a `vtt local` run reports: summary.json's training keys, where its outputs are, and
the held-out evaluation of its best checkpoint (`final_eval.json`, the summary's
`final_eval_*` keys)."""

from __future__ import annotations

from pathlib import Path

from services.run_spec import LocalConfig
from vtt.learning.evaluation import held_out_evaluation


def final_evaluation(cfg: LocalConfig, folder: Path, summary: dict, stop, out) -> dict:
    """The held-out evaluation of the best checkpoint: the summary's final_eval_* keys (none
    when `stop` interrupted it)."""
    final = held_out_evaluation(
        folder, cfg.task, cfg.final_eval_episodes, cfg.final_eval_seed, cfg.eval_workers,
        stop, out, record={
            "task": cfg.task, "fusion": cfg.fusion, "preset": cfg.preset, "seed": cfg.seed,
            "env_steps": summary["env_steps"], "updates": summary["updates"],
            "minutes": cfg.minutes, "train_wall_s": summary["train_wall_s"],
            "worst_model_loss_after_pretrain": summary["worst_model_loss_after_pretrain"],
        }, video_episodes=cfg.video_episodes)
    if final is None:
        return {}
    return {k: final[k] for k in FINAL_KEYS} | {"final_eval": str(folder / "final_eval.json")}


def training_summary(cfg: LocalConfig, result: dict, actor: dict) -> dict:
    """The summary's training part: the learner's `result` and the actor core's summary
    (`vtt.acting.ActorCore.summary`): its env steps, and what its episodes found
    (`actor_episodes`, `actor_successes`, `actor_touching_share`: counted since this
    process started, so a resumed run's count its last segment only)."""
    return {
        "task": cfg.task, "fusion": cfg.fusion, "preset": cfg.preset,
        "env_steps": result["env_steps"], "actor_steps": actor["env_steps"],
        "actor_episodes": actor["episodes"], "actor_successes": actor["successes"],
        "actor_touching_share": actor["touching_share"],
        "updates": result["updates"], "iterations": result["iterations"],
        "weights_version": result["weights_version"],
        "final_eval_success": result["eval_success"], "final_eval_return": result["eval_return"],
        "last_eval_success": result["eval_success"], "last_eval_return": result["eval_return"],
        "completed": result["phase"] == "done", "best_eval": result["best_eval"],
        "worst_model_loss_after_pretrain": result["worst_model_loss_after_pretrain"],
    }


def output_paths(folder: Path) -> dict:
    """Where the run's outputs are (best_checkpoint None before any evaluation)."""
    best = folder / "checkpoints" / "best.pt"
    return {"run_dir": str(folder), "checkpoint": str(folder / "checkpoints" / "latest.pt"),
            "best_checkpoint": str(best) if best.exists() else None,
            "eval_csv": str(folder / "eval.csv"), "plot": str(folder / "eval.png")}


FINAL_KEYS = ("final_eval_success", "random_success", "final_eval_return", "random_return",
              "final_eval_episodes", "final_eval_seed", "best_checkpoint")
