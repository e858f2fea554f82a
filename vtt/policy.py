"""The actor-side policy: fusion encoder + actor head over E envs, with a per-env frame history.

The SLAC actor sees the features of the last S frames and the S-1 actions between them. The
policy keeps that history per env as cached per-frame features, so each step encodes only the
newest frame of every env, in one batch; a new episode's history is padded as SLAC does (the
first feature repeated S times, zero actions). It also keeps the raw frames of the history:
`load_weights` re-encodes them, all envs in one batch, so the history never mixes the
features of two encoders.

    policy = Policy(cfg, num_envs=E)
    policy.load_weights(agent.actor_weights())       # or the Weights message's tensors
    policy.reset()                                   # every env starts an episode
    while True:
        actions = policy.act(obs_batch, explore=True)   # obs_batch: the current o_t of each env
        # ... step env i with actions[i] (or with another action; then tell the policy:)
        # policy.observe(executed_action, env_index=i)
        # ... for an env whose episode ended: policy.reset(i); its next obs is its o_0

`act(obs_batch, explore)` takes {"rgb": uint8 (E, 3, 84, 84), "wrench": float32 (E, 6)} (or a
list of E observation dicts), encodes the E frames in one batch, appends each to its env's
history (the env's first frame after `reset` fills the whole history), and returns float32
actions (E, A) in [-1, 1]: tanh of the mean (explore=False) or a sample (explore=True). The
returned actions are recorded as each env's last action, which enters the history at the next
`act`; `observe` overwrites that record when the env ran a different action (random warm-up,
a scripted expert). No autograd; the encoder runs under bfloat16 autocast when `bf16`
(default: `cfg.bf16`; the encoder's weights are then held in bfloat16, cast once at load), the
actor head and the history stay fp32. The policy runs on `device` (default the CPU, where the
actors run; `cfg.device` is the learner's and is not read here); observations come in and
actions go out as host numpy arrays on any device.

The same encoder forward also gives the alignment and contact logits of each env's newest
frame: `heads()` returns them as numpy (E,) arrays (None for a fusion without an alignment
token), which `vtt.guard` turns into a misalignment score at no extra forward pass.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from vtt import models
from vtt.agent import resolve_device
from vtt.config import AgentConfig
from vtt.guard import has_alignment_head
from vtt.models.sac import TanhGaussianActor, actor_input
from vtt.spec import IMAGE_SHAPE, WRENCH_DIM

PREFIXES = ("encoder", "actor")


class Policy:
    """Encoder + actor head with cached per-frame features for `num_envs` envs."""

    def __init__(
        self, cfg: AgentConfig, num_envs: int = 1, seed: int = 0, bf16: bool | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")

        self.device = resolve_device(str(device))
        self.cfg = cfg
        self.num_envs = num_envs
        self.bf16 = cfg.bf16 if bf16 is None else bf16
        s, a = cfg.seq_len, cfg.action_dim
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.encoder = models.make_encoder(cfg.fusion).eval()
            f = self.encoder.feature_dim
            self.actor = TanhGaussianActor(s * f + (s - 1) * a, a, cfg.sac.hidden).eval()
        if self.bf16:  # a bf16 copy of the weights: no per-step casts of ~12M parameters
            self.encoder.to(torch.bfloat16)
        self.encoder.to(self.device)
        self.actor.to(self.device)
        self.encoder.requires_grad_(False)
        self.actor.requires_grad_(False)
        dev = self.device
        self.generator = torch.Generator(device=dev).manual_seed(seed)
        self.features = torch.zeros(num_envs, s, f, device=dev)  # f_{t-S+1} .. f_t
        # The raw frames behind `features`, re-encoded when new weights arrive.
        self.rgb_history = torch.zeros(num_envs, s, *IMAGE_SHAPE, dtype=torch.uint8, device=dev)
        self.wrench_history = torch.zeros(num_envs, s, WRENCH_DIM, device=dev)
        self.started = torch.zeros(num_envs, dtype=torch.bool, device=dev)  # a history to re-encode
        self.actions = torch.zeros(num_envs, s - 1, a, device=dev)  # a_{t-S+1} .. a_{t-1}
        self.last_action = torch.zeros(num_envs, a, device=dev)  # a_t, enters `actions` next act
        # history starts at the next frame
        self.fresh = torch.ones(num_envs, dtype=torch.bool, device=dev)
        self.has_alignment_head = has_alignment_head(cfg.fusion.name)
        self._heads: tuple[Tensor, Tensor] | None = None  # the last act's (align, contact) logits

    # -- weights ---------------------------------------------------------------------------

    def load_weights(self, weights: Mapping[str, Tensor | np.ndarray]) -> None:
        """Load {'encoder.*', 'actor.*': tensor or array} as given by SlacAgent.actor_weights."""
        parts: dict[str, dict[str, Tensor]] = {p: {} for p in PREFIXES}
        for name, value in weights.items():
            prefix, _, rest = name.partition(".")
            if prefix not in parts or not rest:
                raise ValueError(f"weight {name!r} is neither 'encoder.*' nor 'actor.*'")
            if isinstance(value, np.ndarray):
                value = torch.from_numpy(np.array(value, copy=True))
            parts[prefix][rest] = value
        for prefix, net in (("encoder", self.encoder), ("actor", self.actor)):
            try:
                net.load_state_dict(parts[prefix], strict=True)
            except RuntimeError as exc:
                raise ValueError(f"{prefix} weights do not fit this policy: {exc}") from exc
        self._reencode_history()

    @torch.no_grad()
    def _reencode_history(self) -> None:
        """Features of every env's history from its raw frames under the current encoder,
        in one batch: cached features of the old encoder would mix two encoders' features in
        the actor's input for S steps after every weight swap."""
        envs = self.started.nonzero()[:, 0]
        if len(envs) == 0:
            return
        with self._autocast():
            feature = self.encoder(self.rgb_history[envs], self.wrench_history[envs]).feature
        self.features[envs] = feature

    # -- episodes --------------------------------------------------------------------------

    def reset(self, env_index: int | None = None) -> None:
        """Start a new episode for env `env_index` (every env when None)."""
        if env_index is None:
            self.fresh[:] = True
            self.last_action.zero_()
            return
        self._check_index(env_index)
        self.fresh[env_index] = True
        self.last_action[env_index] = 0.0

    def observe(self, action: np.ndarray | Sequence[float], env_index: int | None = None) -> None:
        """Record the action env `env_index` actually executed (all envs' (E, A) when None)."""
        a = torch.as_tensor(np.asarray(action, dtype=np.float32)).to(self.device)
        if env_index is None:
            if tuple(a.shape) != tuple(self.last_action.shape):
                raise ValueError(
                    f"actions must be {tuple(self.last_action.shape)}, got {tuple(a.shape)}"
                )
            self.last_action.copy_(a)
            return
        self._check_index(env_index)
        if tuple(a.shape) != (self.cfg.action_dim,):
            raise ValueError(f"action must be ({self.cfg.action_dim},), got {tuple(a.shape)}")
        self.last_action[env_index] = a

    # -- acting ----------------------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs_batch: Mapping[str, np.ndarray] | Sequence[Mapping[str, np.ndarray]],
            explore: bool) -> np.ndarray:
        """Push each env's newest frame into its history and return actions (E, A) float32."""
        rgb, wrench = self._stack(obs_batch)
        rgb, wrench = rgb.to(self.device), wrench.to(self.device)  # no-ops on the CPU
        with self._autocast():
            out = self.encoder(rgb, wrench)  # (E, F) fp32: only the newest frames
        feature = out.feature
        self._heads = (out.align_logit, out.contact_logit)
        self.features = _push(self.features, feature, self.fresh)
        self.rgb_history = _push(self.rgb_history, rgb, self.fresh)
        self.wrench_history = _push(self.wrench_history, wrench, self.fresh)
        self.started[:] = True
        if self.actions.shape[1] > 0:
            shifted_a = torch.cat([self.actions[:, 1:], self.last_action[:, None]], dim=1)
            fresh = self.fresh.view(-1, 1, 1)
            self.actions = torch.where(fresh, torch.zeros_like(shifted_a), shifted_a)
        self.fresh[:] = False
        x = self.actor_input()
        if explore:
            action = self.actor.sample(x, self.generator)[0]
        else:
            action = self.actor(x)
        self.last_action = action.clone()
        return action.cpu().numpy().astype(np.float32, copy=True)

    def heads(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(align logits (E,), contact logits (E,)) of the last `act`'s frames, float32; None
        before the first act or for a fusion without an alignment head."""
        if self._heads is None or not self.has_alignment_head:
            return None
        align, contact = self._heads
        return (align.cpu().numpy().astype(np.float32), contact.cpu().numpy().astype(np.float32))

    def actor_input(self) -> Tensor:
        """The actor's input (E, S*F + (S-1)*A) from the current histories."""
        return actor_input(self.features, self.actions)

    # -- helpers ---------------------------------------------------------------------------

    def _autocast(self) -> torch.autocast:
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16)

    def _check_index(self, env_index: int) -> None:
        if not 0 <= env_index < self.num_envs:
            raise ValueError(f"env_index must be in 0..{self.num_envs - 1}, got {env_index}")

    def _stack(self, obs_batch) -> tuple[Tensor, Tensor]:
        if not isinstance(obs_batch, Mapping):
            obs_batch = {
                "rgb": np.stack([o["rgb"] for o in obs_batch]),
                "wrench": np.stack([o["wrench"] for o in obs_batch]),
            }
        rgb = np.asarray(obs_batch["rgb"])
        wrench = np.asarray(obs_batch["wrench"], dtype=np.float32)
        e = self.num_envs
        if rgb.shape != (e, *IMAGE_SHAPE) or rgb.dtype != np.uint8:
            raise ValueError(f"obs rgb must be uint8 {(e, *IMAGE_SHAPE)}, got {rgb.dtype} "
                             f"{rgb.shape}")
        if wrench.shape != (e, WRENCH_DIM):
            raise ValueError(f"obs wrench must be ({e}, {WRENCH_DIM}), got {wrench.shape}")
        return torch.from_numpy(np.ascontiguousarray(rgb)), torch.from_numpy(wrench)


def _push(history: Tensor, newest: Tensor, fresh: Tensor) -> Tensor:
    """history (E, S, ...) shifted by one with `newest` (E, ...) appended; an env that is
    `fresh` gets its newest entry repeated S times instead (SLAC's padding)."""
    shifted = torch.cat([history[:, 1:], newest[:, None]], dim=1)
    padded = newest[:, None].expand_as(history)
    return torch.where(fresh.view(-1, *([1] * (history.dim() - 1))), padded, shifted)
