"""The vision-touch guard: VTT's alignment (and contact) head as a live sensor-fault detector.

Every policy step already runs the fusion encoder on the newest (image, wrench) pair, and a
fusion with an alignment token also returns its alignment and contact logits (`FusionOutput`).
From them, with no second forward pass:

    step score  s_t = (1 - w) * (1 - P(aligned)) + w * |P(contact) - c_t|
                      (c_t the measured contact label; without one, s_t = 1 - P(aligned))
    smoothed    m_t = mean of the last `window` step scores of the episode
    rule        trips when m_t > threshold (or, two-sided, m_t < low) for `k`
                consecutive steps

`w` is `GuardConfig.contact_weight`. Scores are in [0, 1]; high means image and touch
disagree. `Guard` keeps the per-env windows and run lengths of E envs; `calibrate` picks the
threshold from clean episodes' step scores for a false-alarm rate per step and
`save_calibration` / `load_calibration` write and read the file the actors take
(`vtt guard calibrate`). Two-sided (`low` set; `calibrate(two_sided=True)` splits the
false-alarm rate between the sides): a fault can also make the head *more* sure that image
and touch agree than it is on clean steps (an occluded camera, a wrench dropout on the
trained peg checkpoint: docs/RESULTS.md), and a band catches both directions. The fusions without an alignment token (concat, poe: their linear
heads on the fused vector are not the paper's alignment token) report no score
(`has_alignment_head`), and arming a guard on one is a one-line error (`check_fusion`).

The frozen-image rule (`frozen_k`, off at 0) sits beside the score: an env whose frame is
bit-identical to the one before for `frozen_k` consecutive steps is stopped for reason
`frozen_image`. The head cannot see a frozen camera while the hand moves in free space (the
stale image and the fresh wrench still agree), but a live camera never repeats a frame
exactly (sensor noise), nor does the simulator while the arm moves; the clean episodes of
`vtt guard calibrate` count how often it would fire (`frozen_alarm_rate`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

CALIBRATION_FORMAT = "vtt-guard/1"
# the fusions whose encoder has VTT's alignment and contact tokens
FUSIONS_WITH_ALIGNMENT = ("vtt", "mult")
STOP_REASON = "misalignment"
FROZEN_REASON = "frozen_image"
STOP_REASONS = (STOP_REASON, FROZEN_REASON)


class GuardError(ValueError):
    """A guard that cannot be armed: no alignment head, a bad threshold or calibration."""


@dataclass
class GuardConfig:
    """The rule's knobs (the robot config's `guard` section; a calibration file gives the
    threshold). `threshold` None: not armed (scores are still reported)."""

    threshold: float | None = None  # smoothed score above which a step counts, in (0, 1)
    low: float | None = None  # two-sided: smoothed score below which a step counts too
    k: int | None = None  # consecutive counted steps that stop it; None: calibration's or 5
    window: int = 5  # steps averaged into the smoothed score
    contact_weight: float = 0.0  # w: share of the contact disagreement in the step score
    calibration: str | None = None  # a `vtt guard calibrate` file: threshold, window, weight
    # consecutive steps with a frame bit-identical to the one before that stop it (0: off);
    # None: the calibration's, else 0
    frozen_k: int | None = None

    def __post_init__(self) -> None:
        if self.calibration is not None:
            cal = load_calibration(self.calibration)
            if self.threshold is None:
                self.threshold = cal["threshold"]
                if self.low is None:
                    self.low = cal.get("low")
            self.window = int(cal.get("window", self.window))
            if self.k is None:
                self.k = cal.get("k")
            self.contact_weight = float(cal.get("contact_weight", self.contact_weight))
            if self.frozen_k is None:
                self.frozen_k = cal.get("frozen_k")
        if self.k is None:
            self.k = 5
        if self.frozen_k is None:
            self.frozen_k = 0
        if isinstance(self.frozen_k, bool) or not isinstance(self.frozen_k, int) or \
                self.frozen_k < 0:
            raise GuardError(f"guard frozen_k must be an integer >= 0 (0: off), got "
                             f"{self.frozen_k!r}")
        check_threshold(self.threshold)
        check_threshold(self.low)
        if self.low is not None and (self.threshold is None or self.low >= self.threshold):
            raise GuardError(f"guard low must be below the threshold, got low={self.low} "
                             f"threshold={self.threshold}")
        if isinstance(self.k, bool) or not isinstance(self.k, int) or \
                not isinstance(self.window, int) or int(self.k) < 1 or int(self.window) < 1:
            raise GuardError(f"guard k and window must be >= 1, got k={self.k} "
                             f"window={self.window}")
        if not 0.0 <= float(self.contact_weight) <= 1.0:
            raise GuardError(f"guard contact_weight must be in [0, 1], got {self.contact_weight}")

    @property
    def armed(self) -> bool:
        """The score's rule can stop an env (a threshold is set)."""
        return self.threshold is not None

    @property
    def active(self) -> bool:
        """Some rule can stop an env: the score's or the frozen-image one."""
        return self.armed or self.frozen_k > 0

    @classmethod
    def from_dict(cls, data: dict) -> GuardConfig:
        if not isinstance(data, dict):
            raise GuardError(f"guard config must be an object, got {type(data).__name__}")
        known = {"threshold", "low", "k", "window", "contact_weight", "calibration", "frozen_k"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise GuardError(f"unknown guard config key(s) {unknown}; allowed: {sorted(known)}")
        return cls(**data)


def check_threshold(threshold) -> None:
    """GuardError unless `threshold` is None or a number in (0, 1)."""
    if threshold is None:
        return
    if isinstance(threshold, bool) or not isinstance(threshold, int | float) or \
            not math.isfinite(threshold) or not 0.0 < threshold < 1.0:
        raise GuardError(f"guard threshold must be a number in (0, 1), got {threshold!r}")


def has_alignment_head(fusion: str) -> bool:
    return fusion in FUSIONS_WITH_ALIGNMENT


def check_fusion(fusion: str) -> None:
    """GuardError when `fusion` has no alignment head to guard with."""
    if not has_alignment_head(fusion):
        raise GuardError(f"the guard needs an alignment head: fusion {fusion!r} has none "
                         f"(use one of {', '.join(FUSIONS_WITH_ALIGNMENT)}, or --guard off)")


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(np.asarray(x, np.float64), -60.0, 60.0)))


def roc_auc(positive, negative) -> float | None:
    """P(a positive scores above a negative) + half the ties (Mann-Whitney U over the two
    sizes); None when either side is empty."""
    pos, neg = np.asarray(positive, float).ravel(), np.asarray(negative, float).ravel()
    if len(pos) == 0 or len(neg) == 0:
        return None
    values = np.concatenate([pos, neg])
    order = values.argsort(kind="mergesort")
    _, first, counts = np.unique(values[order], return_index=True, return_counts=True)
    ranks = np.empty(len(values))
    ranks[order] = np.repeat(first + (counts + 1) / 2.0, counts)  # ties: their mean rank
    u = ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2.0
    return float(u / (len(pos) * len(neg)))


def step_scores(align_logit, contact_logit=None, contact=None,
                contact_weight: float = 0.0) -> np.ndarray:
    """Per-step scores in [0, 1] (float64, the logits' shape); see the module docstring."""
    score = 1.0 - sigmoid(align_logit)
    if contact_weight > 0 and contact_logit is not None and contact is not None:
        disagree = np.abs(sigmoid(contact_logit) - np.asarray(contact, np.float64))
        score = (1.0 - contact_weight) * score + contact_weight * disagree
    return np.clip(score, 0.0, 1.0)


def smooth(scores: Sequence[float], window: int) -> np.ndarray:
    """The smoothed series of one episode: m_t = mean(s_{max(0,t-window+1)..t})."""
    s = np.asarray(scores, np.float64)
    if len(s) == 0:
        return s
    c = np.concatenate([[0.0], np.cumsum(s)])
    t = np.arange(1, len(s) + 1)
    lo = np.maximum(0, t - window)
    return (c[t] - c[lo]) / (t - lo)


def run_minimum(smoothed: Sequence[float], k: int) -> np.ndarray:
    """r_t = min(m_{t-k+1..t}) (-inf before k steps): the rule trips at t iff r_t > threshold."""
    m = np.asarray(smoothed, np.float64)
    out = np.full(len(m), -np.inf)
    for t in range(k - 1, len(m)):
        out[t] = m[t - k + 1:t + 1].min()
    return out


def run_maximum(smoothed: Sequence[float], k: int) -> np.ndarray:
    """r_t = max(m_{t-k+1..t}) (+inf before k steps): the low side trips at t iff r_t < low."""
    m = np.asarray(smoothed, np.float64)
    out = np.full(len(m), np.inf)
    for t in range(k - 1, len(m)):
        out[t] = m[t - k + 1:t + 1].max()
    return out


def outside(m: float, threshold: float, low: float | None = None) -> bool:
    """Whether a smoothed score counts towards a trip: above the threshold, or below `low`."""
    return m > threshold or (low is not None and m < low)


def first_trip(smoothed: Sequence[float], threshold: float, k: int, start: int = 0,
               low: float | None = None) -> int | None:
    """The first step index >= `start` at which the rule trips, or None."""
    run = 0
    for t, m in enumerate(np.asarray(smoothed, np.float64)):
        run = run + 1 if outside(m, threshold, low) else 0
        if t >= start and run >= k:
            return t
    return None


class Guard:
    """Windows and run lengths of E envs; `update` after every policy step."""

    def __init__(self, cfg: GuardConfig, num_envs: int = 1):
        self.cfg = cfg
        self.num_envs = num_envs
        self._scores: list[list[float]] = [[] for _ in range(num_envs)]
        self.run = [0] * num_envs
        self.last = [float("nan")] * num_envs  # smoothed score of the latest step
        self._frame: list[np.ndarray | None] = [None] * num_envs
        self.same = [0] * num_envs  # consecutive frames equal to the one before
        self.reason: list[str | None] = [None] * num_envs  # why the latest trip tripped

    def reset(self, env_index: int | None = None) -> None:
        for i in range(self.num_envs) if env_index is None else [env_index]:
            self._scores[i], self.run[i], self.last[i] = [], 0, float("nan")
            self._frame[i], self.same[i], self.reason[i] = None, 0, None

    def update(self, align_logit, contact_logit=None, contact=None,
               frames=None) -> tuple[np.ndarray, list[bool]]:
        """Step scores (E,) of this step and, per env, whether a rule trips now (its reason
        in `reason`). `frames` (E images, or None) feed the frozen-image rule."""
        s = step_scores(align_logit, contact_logit, contact, self.cfg.contact_weight)
        trips = []
        for i in range(self.num_envs):
            window = self._scores[i]
            window.append(float(s[i]))
            if len(window) > self.cfg.window:
                del window[0]
            self.last[i] = m = float(np.mean(window))
            over = self.cfg.armed and outside(m, self.cfg.threshold, self.cfg.low)
            self.run[i] = self.run[i] + 1 if over else 0
            frozen = False
            if self.cfg.frozen_k > 0 and frames is not None:
                frame = np.asarray(frames[i])
                previous = self._frame[i]
                same = previous is not None and np.array_equal(frame, previous)
                self.same[i] = self.same[i] + 1 if same else 0
                self._frame[i] = frame.copy()
                frozen = self.same[i] >= self.cfg.frozen_k
            tripped = bool(self.cfg.armed and self.run[i] >= self.cfg.k)
            self.reason[i] = FROZEN_REASON if frozen else STOP_REASON if tripped else None
            trips.append(frozen or tripped)
        return s, trips


def same_frame_runs(same: Sequence[bool]) -> np.ndarray:
    """n_t = how many consecutive steps up to t had a frame equal to the one before (the
    frozen-image rule trips at t iff n_t >= frozen_k)."""
    out = np.zeros(len(same), np.int64)
    run = 0
    for t, flag in enumerate(same):
        run = run + 1 if flag else 0
        out[t] = run
    return out


def calibrate(episode_scores: Sequence[Sequence[float]], false_alarm_rate: float, k: int,
              window: int, two_sided: bool = False) -> dict:
    """The threshold at which the rule (window, k) fires on at most `false_alarm_rate` of the
    clean episodes' steps: the (1 - rate) quantile of the run minima of the smoothed scores
    (the highest one when the episodes hold fewer than 1/rate steps). `two_sided`: half the
    rate for each side, and `low` the (rate / 2) quantile of the run maxima (the lowest)."""
    if not 0.0 < false_alarm_rate < 1.0:
        raise GuardError(f"false-alarm rate must be in (0, 1), got {false_alarm_rate}")
    smoothed = [smooth(s, window) for s in episode_scores if len(s)]
    runs = np.concatenate([run_minimum(m, k) for m in smoothed] or [np.zeros(0)])
    finite = runs[np.isfinite(runs)]
    if len(finite) == 0:
        raise GuardError(f"no clean episode lasted k={k} steps: nothing to calibrate on")
    rate = false_alarm_rate / 2 if two_sided else false_alarm_rate
    q = float(np.quantile(finite, 1.0 - rate, method="higher"))
    threshold = float(min(max(q, 2e-6), 1.0 - 1e-6))
    fired = runs > threshold
    low = None
    if two_sided:
        highs = np.concatenate([run_maximum(m, k) for m in smoothed])
        lq = float(np.quantile(highs[np.isfinite(highs)], rate, method="lower"))
        low = float(min(max(lq, 1e-6), threshold - 1e-6))
        fired = fired | (highs < low)
    fired = float(np.mean(fired))
    return {"threshold": threshold, "low": low, "k": int(k), "window": int(window),
            "false_alarm_rate": float(false_alarm_rate), "calibration_alarm_rate": fired,
            "steps": int(sum(len(s) for s in episode_scores)),
            "episodes": len(episode_scores)}


def save_calibration(path, record: dict) -> None:
    check_threshold(record.get("threshold"))
    check_threshold(record.get("low"))
    Path(path).write_text(json.dumps({"format": CALIBRATION_FORMAT, **record}, indent=1) + "\n")


def load_calibration(path) -> dict:
    """A calibration file's record; GuardError (one line) on a missing or bad file."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise GuardError(f"guard calibration file {str(p)!r} does not exist "
                         "(write one with `vtt guard calibrate`)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise GuardError(f"guard calibration file {str(p)!r} is not readable JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
        raise GuardError(f"{str(p)!r} is not a guard calibration ({CALIBRATION_FORMAT}) file")
    check_threshold(data.get("threshold"))
    check_threshold(data.get("low"))
    if data.get("threshold") is None:
        raise GuardError(f"guard calibration file {str(p)!r} holds no threshold")
    return data


def describe(cfg: GuardConfig) -> dict:
    return asdict(cfg)
