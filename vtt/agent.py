"""SLAC with a visuo-tactile fusion encoder: the learner's update steps.

`SlacAgent(cfg)` owns the fusion encoder, the latent model, the actor, the twin critic (and its
target), the temperature and the optimisers; one method per update, as slac.pytorch's algo.py:

    agent.update_model(batch)            KL + image NLL + reward NLL + l_VTT, one Adam step on
                                         the encoder and the latent model (lr 1e-4)
    agent.update_sac(batch)              critic, actor and temperature steps on the latent state
    agent.update_alignment(misaligned, aligned)   BCE(align logit, 0) on misaligned pairs;
                                         steps the encoder only, through the model optimiser
                                         as the reference does (`cfg.alignment_step` "shared"),
                                         or, with "own", a balanced BCE with half the frames
                                         from `aligned` and an Adam of its own
    agent.iteration(model_batch, sac_batch, misaligned_batch)   the three above, in that order

Batches are the numpy dicts of the shared contract (rgb uint8 (B, S+1, 3, 84, 84), wrench
(B, S+1, 6), contact (B, S+1), action (B, S, A), reward (B, S), done (B, S)); each array goes
to the device in one copy (pinned and non-blocking on CUDA). Every update returns a dict of
float losses.

Where the critic's gradient goes is `cfg.sac.critic_grad_to_encoder`: False (the default, as
the reference code) encodes the SAC batch once under no_grad, so the critic and actor train on
fixed features; True (as the paper says) lets the critic loss flow through the latent posterior
into the fusion encoder, and the critic optimiser then also steps the encoder. The actor never
sends gradient into the encoder.

With `cfg.curiosity.scale` > 0 the SAC step first scores the surprise of the wrench felt at
the window's last step under the touch predictor (vtt/models/curiosity.py; z_t and a_t in)
and adds `scale` x it to the critic's reward (the reward model still fits the task's reward),
then takes the predictor's own Adam step; `sac/intrinsic` (the mean intrinsic reward) and
`sac/touch` (the predictor's loss) are logged.

`cfg.bf16` autocasts the fusion encoder and the image decoder to bfloat16 (CPU and CUDA); every
loss is computed in float32.
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from vtt import models
from vtt.config import AgentConfig
from vtt.guard import roc_auc
from vtt.models.curiosity import TouchPredictor
from vtt.models.latent import LatentModel
from vtt.models.sac import TanhGaussianActor, TwinQ, actor_inputs_of_window, soft_update
from vtt.spec import BATCH_KEYS, DEMO_WINDOWS, IMAGE_SHAPE, WRENCH_DIM, batch_shapes

ALIGNMENT_STEPS = ("shared", "own")  # cfg.alignment_step: see AgentConfig and update_alignment


def resolve_device(name: str) -> torch.device:
    """'auto' -> CUDA when present, else CPU; anything else must be a usable torch device."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ValueError(f"unknown device {name!r}; use 'auto', 'cpu' or 'cuda[:N]'") from exc
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} asked for, but CUDA is not available here")
    return device


def check_batch(batch: Mapping[str, np.ndarray], seq_len: int, action_dim: int) -> int:
    """Check a batch against the shared contract (`vtt.spec`); return B. ValueError says what
    is wrong."""
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise ValueError(f"batch lacks {missing}; a batch holds {list(BATCH_KEYS)}")
    rgb = batch["rgb"]
    if rgb.ndim != 5 or tuple(rgb.shape[1:]) != (seq_len + 1, *IMAGE_SHAPE):
        raise ValueError(
            f"batch rgb must be (B, {seq_len + 1}, {', '.join(map(str, IMAGE_SHAPE))}), "
            f"got {tuple(rgb.shape)}"
        )
    b = rgb.shape[0]
    for key, (shape, dtype) in batch_shapes(b, seq_len, action_dim).items():
        arr = batch[key]
        if tuple(arr.shape) != shape or arr.dtype != dtype:
            raise ValueError(
                f"batch {key} must be {np.dtype(dtype).name} {shape}, "
                f"got {arr.dtype} {tuple(arr.shape)}"
            )
    return b


def random_batch(
    batch_size: int,
    seq_len: int,
    action_dim: int,
    seed: int | np.random.Generator = 0,
    contact_rate: float = 0.5,
    done_rate: float = 0.2,
) -> dict[str, np.ndarray]:
    """A batch of the shared contract filled with random data (benchmarks and tests)."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    s1 = seq_len + 1
    return {
        "rgb": rng.integers(0, 256, (batch_size, s1, *IMAGE_SHAPE), dtype=np.uint8),
        "wrench": (rng.standard_normal((batch_size, s1, WRENCH_DIM)) * 10).astype(np.float32),
        "contact": (rng.random((batch_size, s1)) < contact_rate).astype(np.float32),
        "action": rng.uniform(-1, 1, (batch_size, seq_len, action_dim)).astype(np.float32),
        "reward": rng.standard_normal((batch_size, seq_len)).astype(np.float32),
        "done": (rng.random((batch_size, seq_len)) < done_rate).astype(np.float32),
    }


def real_steps(batch: Mapping[str, Tensor]) -> Tensor:
    """(B, S) float: 1 where step t of a window happened, 0 where it is padding.

    The store pads a window that starts before its episode's reset frame with that frame
    repeated and zero action, reward and done (docs/REPLAY.md), as the actor's `Policy` pads
    its history; a step is padding exactly when it looks like that: the same frame before and
    after, an all-zero action and a zero reward. (A real step that matched would be a no-op
    copy of its frame, and masking it loses nothing.)
    """
    rgb = batch["rgb"]
    same_frame = (rgb[:, 1:] == rgb[:, :-1]).flatten(2).all(-1)
    still = (batch["action"] == 0).all(-1) & (batch["reward"] == 0)
    return (~(same_frame & still)).float()


def l_vtt(align_logit: Tensor | None, aligned: bool, contact_logit: Tensor | None = None,
          contact: Tensor | None = None, reduction: str = "mean") -> dict[str, Tensor]:
    """The VTT self-supervision l_VTT on encoder outputs, as BCE-with-logits terms: "align"
    (the alignment token's logit against 1 for frames whose image and wrench belong together,
    0 for the misaligned pairs of the alignment step) and "contact" (the contact token's logit
    against the batch's contact label). A term whose logit is None is left out; `reduction`
    applies to every term. The model step takes both on its aligned windows; the alignment
    step (`update_alignment`) computes its own BCE on its frames, the encoder only stepping."""
    terms: dict[str, Tensor] = {}
    if align_logit is not None:
        target = torch.ones_like(align_logit) if aligned else torch.zeros_like(align_logit)
        terms["align"] = F.binary_cross_entropy_with_logits(align_logit, target,
                                                            reduction=reduction)
    if contact_logit is not None:
        terms["contact"] = F.binary_cross_entropy_with_logits(contact_logit, contact,
                                                              reduction=reduction)
    return terms


class SlacAgent:
    """The learner side of VTT-SLAC; see the module docstring."""

    def __init__(self, cfg: AgentConfig) -> None:
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        s, a = cfg.seq_len, cfg.action_dim
        if s < 1 or a < 1:
            raise ValueError(f"seq_len and action_dim must be >= 1, got {s} and {a}")

        # Build on the CPU from the seed without touching the global RNG, then move.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.encoder = models.make_encoder(cfg.fusion)
            f = self.encoder.feature_dim
            lat = cfg.latent
            self.latent = LatentModel(
                f, a, lat.z1_dim, lat.z2_dim, lat.hidden, lat.decoder_channels, lat.image_std
            )
            self.actor = TanhGaussianActor(s * f + (s - 1) * a, a, cfg.sac.hidden)
            self.critic = TwinQ(self.latent.z_dim, a, cfg.sac.hidden)
            self.critic_target = TwinQ(self.latent.z_dim, a, cfg.sac.hidden)
            if not cfg.sac.bc_weight >= 0:
                raise ValueError(f"sac.bc_weight must be >= 0, got {cfg.sac.bc_weight}")
            cur = cfg.curiosity
            if cur.scale < 0:
                raise ValueError(f"curiosity.scale must be >= 0, got {cur.scale}")
            self.touch = (TouchPredictor(self.latent.z_dim, a, cur.hidden,
                                         wrench_scale=cfg.fusion.wrench_scale, clip=cur.clip)
                          if cur.scale > 0 else None)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        for net in self.networks.values():
            net.to(self.device)
        # Convolutions run channels-last (oneDNN / cuDNN's fast layout): the same values, only
        # the memory layout of the 4-D weights and images differs.
        self.encoder.to(memory_format=torch.channels_last)
        self.encoder.image_memory_format = torch.channels_last
        self.latent.decoder.to(memory_format=torch.channels_last)

        self.log_alpha = torch.tensor(
            [math.log(cfg.sac.init_alpha)], device=self.device, requires_grad=True
        )
        self.target_entropy = -float(a)

        # Fused Adam: the same update as the reference's Adam, in one kernel over all
        # parameters (the per-tensor loop costs ~0.8 s a step at paper size on 2 CPU cores).
        def adam(params, lr: float) -> torch.optim.Adam:
            return torch.optim.Adam(params, lr=lr, fused=True)

        enc_params = list(self.encoder.parameters())
        self.optim_model = adam(enc_params + list(self.latent.parameters()), cfg.latent.lr)
        if cfg.alignment_step not in ALIGNMENT_STEPS:
            raise ValueError(f"alignment_step must be one of {ALIGNMENT_STEPS}, "
                             f"got {cfg.alignment_step!r}")
        self.optim_align = (adam(enc_params, cfg.latent.lr)
                            if cfg.alignment_loss and cfg.alignment_step == "own" else None)
        critic_params = list(self.critic.parameters())
        if cfg.sac.critic_grad_to_encoder:
            critic_params += enc_params
        self.optim_critic = adam(critic_params, cfg.sac.lr)
        self.optim_actor = adam(self.actor.parameters(), cfg.sac.lr)
        self.optim_alpha = adam([self.log_alpha], cfg.sac.lr)
        self.optim_touch = (adam(self.touch.parameters(), cfg.curiosity.lr)
                            if self.touch is not None else None)

        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.seed)
        self.steps = {"model": 0, "sac": 0, "alignment": 0}

    # -- plumbing ---------------------------------------------------------------------------

    @property
    def networks(self) -> dict[str, nn.Module]:
        nets = {
            "encoder": self.encoder,
            "latent": self.latent,
            "actor": self.actor,
            "critic": self.critic,
            "critic_target": self.critic_target,
        }
        if self.touch is not None:
            nets["touch"] = self.touch
        return nets

    @property
    def optimisers(self) -> dict[str, torch.optim.Optimizer]:
        return {
            "optim_model": self.optim_model,
            "optim_critic": self.optim_critic,
            "optim_actor": self.optim_actor,
            "optim_alpha": self.optim_alpha,
        } | ({"optim_touch": self.optim_touch} if self.optim_touch is not None else {}) | (
            {"optim_align": self.optim_align} if self.optim_align is not None else {})

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.detach().exp()

    def autocast(self) -> contextlib.AbstractContextManager:
        """bfloat16 autocast for the heavy parts when `cfg.bf16`, else a no-op."""
        if not self.cfg.bf16:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)

    def to_device(self, batch: Mapping[str, np.ndarray]) -> dict[str, Tensor]:
        """Check a host batch and move it: one (pinned, non-blocking on CUDA) copy per array."""
        check_batch(batch, self.cfg.seq_len, self.cfg.action_dim)
        cuda = self.device.type == "cuda"
        out = {}
        with warnings.catch_warnings():
            # batches decoded from the wire are read-only views; the updates never write to
            # their inputs, so sharing that memory is safe and saves a copy of ~47 MB
            warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
            for key in BATCH_KEYS:
                t = torch.from_numpy(np.ascontiguousarray(batch[key]))
                out[key] = t.pin_memory().to(self.device, non_blocking=True) if cuda else t
        return out

    def _chunks(self, n: int) -> list[slice]:
        """Slices of `cfg.encode_chunk` frames on the CPU (cache-sized pieces), else one."""
        c = self.cfg.encode_chunk
        if self.device.type != "cpu" or c <= 0 or n <= c:
            return [slice(0, n)]
        return [slice(i, min(i + c, n)) for i in range(0, n, c)]

    def encode(self, rgb: Tensor, wrench: Tensor, with_aux: bool = False):
        """Encode frames (..., 3, 84, 84) + wrenches (..., 6) under the bf16 autocast when on
        (the encoder converts the frames to channels-last); outputs keep the leading shape and
        are fp32. Without autograd the frames go through in `_chunks` (each frame is encoded
        on its own anyway)."""
        lead = rgb.shape[:-3]
        flat = rgb.reshape(-1, *rgb.shape[-3:])
        flat_wrench = wrench.reshape(-1, wrench.shape[-1])
        pieces = self._chunks(flat.shape[0]) if not torch.is_grad_enabled() else [slice(None)]
        outs, auxes = [], []
        with self.autocast():
            for piece in pieces:
                out, aux = self.encoder.forward_with_aux(flat[piece], flat_wrench[piece])
                outs.append(out)
                auxes.append(aux)
        parts = zip(*outs, strict=True)
        out = type(outs[0])(*(torch.cat(ts).reshape(*lead, *ts[0].shape[1:]) for ts in parts))
        if with_aux:
            aux = {k: torch.cat([a[k] for a in auxes]).reshape(lead) for k in auxes[0]}
            return out, aux
        return out

    def _decoder_autocast(self) -> contextlib.AbstractContextManager | None:
        """The decoder's autocast (bf16 when `cfg.bf16`); with channels-last weights its bf16
        transposed convolutions are faster than fp32 on the CPU too (measured)."""
        return self.autocast() if self.cfg.bf16 else None

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    @staticmethod
    def _floats(losses: dict[str, Tensor]) -> dict[str, float]:
        """Detach a dict of scalar tensors to floats with one device-to-host copy."""
        if not losses:
            return {}
        values = torch.stack([v.detach().float().reshape(()) for v in losses.values()]).tolist()
        return dict(zip(losses, values, strict=True))

    # -- the model step -----------------------------------------------------------------------

    def update_model(self, batch: Mapping[str, np.ndarray]) -> dict[str, float]:
        """One Adam step on encoder + latent model: KL + image + reward + l_VTT."""
        b = self.to_device(batch)
        # (B, S+1, 3, 84, 84) in [0, 1], the NLL target too; channels-last in memory, as the
        # encoder and the decoder's output are (no layout conversions).
        rgb = b["rgb"]
        images = rgb.reshape(-1, *IMAGE_SHAPE).to(torch.float32, memory_format=torch.channels_last)
        images = images.mul_(1.0 / 255.0).view(rgb.shape)
        out, aux = self.encode(images, b["wrench"], with_aux=True)  # B*(S+1) frames, once
        losses = self.latent.calculate_loss(
            out.feature,
            images,
            b["action"],
            b["reward"],
            step_mask=real_steps(b),
            generator=self.generator,
            decoder_autocast=self._decoder_autocast(),
        )
        # l_VTT: every frame of a window is aligned; contact from the batch label
        in_model_step = self.cfg.alignment_loss and self.optim_align is None
        losses |= l_vtt(out.align_logit if in_model_step else None, aligned=True,
                        contact_logit=out.contact_logit if self.cfg.contact_loss else None,
                        contact=b["contact"])
        total = sum(losses.values())
        self.optim_model.zero_grad(set_to_none=True)
        total.backward()
        self.optim_model.step()
        self.steps["model"] += 1
        losses["total"] = total
        for key, value in aux.items():  # extra encoder diagnostics (PoE's KL), not optimised
            losses[f"aux_{key}"] = value.mean()
        return self._floats(losses)

    # -- the SAC step -------------------------------------------------------------------------

    def _latent_states(self, b: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Features (B, S+1, F) of every frame, encoded once, and z_t, z_{t+1} of each window.

        With the critic's gradient stopped, all of it runs under no_grad; otherwise z_t keeps
        the graph into the encoder (features are detached for the actor either way).
        """
        grad = self.cfg.sac.critic_grad_to_encoder
        with torch.set_grad_enabled(grad):
            features = self.encode(b["rgb"], b["wrench"]).feature
            _, _, z1, z2 = self.latent.sample_posterior(features, b["action"], self.generator)
        z = torch.cat([z1, z2], dim=-1)
        return features.detach(), z[:, -2], z[:, -1].detach()

    def update_critic(
        self, z: Tensor, next_z: Tensor, action: Tensor, next_x: Tensor, reward: Tensor,
        done: Tensor,
    ) -> dict[str, Tensor]:
        """Soft Bellman residual of both Q heads against the target critic."""
        q1, q2 = self.critic(z, action)
        with torch.no_grad():
            next_action, next_log_pi = self.actor.sample(next_x, self.generator)
            nq1, nq2 = self.critic_target(next_z, next_action)
            next_q = torch.min(nq1, nq2) - self.alpha * next_log_pi
            target_q = reward + (1.0 - done) * self.cfg.sac.gamma * next_q
        loss = (q1 - target_q).pow(2).mean() + (q2 - target_q).pow(2).mean()
        self.optim_critic.zero_grad(set_to_none=True)
        loss.backward()
        self.optim_critic.step()
        return {"critic": loss, "q": q1.detach().mean()}

    def update_actor(self, z: Tensor, x: Tensor, demo_action: Tensor | None = None
                     ) -> dict[str, Tensor]:
        """Actor: min_pi E[alpha log pi - min Q] (+ bc_weight x the squared error of its mean
        action against `demo_action`, the last rows' demonstrated actions, when given); then
        the temperature toward -|A| entropy."""
        action, log_pi = self.actor.sample(x, self.generator)
        self.critic.requires_grad_(False)  # the actor loss must not leave gradients on Q
        try:
            q1, q2 = self.critic(z.detach(), action)
        finally:
            self.critic.requires_grad_(True)
        loss_actor = (self.alpha * log_pi - torch.min(q1, q2)).mean()
        bc = {}
        if demo_action is not None:
            mse = (self.actor(x[-demo_action.shape[0]:]) - demo_action).pow(2).sum(-1).mean()
            loss_actor = loss_actor + self.cfg.sac.bc_weight * mse
            bc = {"bc": mse.detach()}
        self.optim_actor.zero_grad(set_to_none=True)
        loss_actor.backward()
        self.optim_actor.step()

        entropy = -log_pi.detach().mean()
        loss_alpha = -(self.log_alpha * (self.target_entropy - entropy)).sum()
        self.optim_alpha.zero_grad(set_to_none=True)
        loss_alpha.backward()
        self.optim_alpha.step()
        return {"actor": loss_actor, "alpha_loss": loss_alpha, "entropy": entropy,
                "alpha": self.alpha[0], **bc}

    def update_sac(self, batch: Mapping[str, np.ndarray]) -> dict[str, float]:
        """Critic, actor and temperature steps on one SAC batch, then the target update."""
        b = self.to_device(batch)
        features, z, next_z = self._latent_states(b)
        x, next_x = actor_inputs_of_window(features, b["action"])
        action = b["action"][:, -1]
        reward = b["reward"][:, -1:]
        done = b["done"][:, -1:]
        curious = {}
        if self.touch is not None:  # the surprise of the wrench felt at t+1, then learn it
            next_wrench = b["wrench"][:, -1]
            error = self.touch.error(z, action, next_wrench)  # one forward for both
            surprise = self.touch.clipped(error)
            reward = reward + self.cfg.curiosity.scale * surprise
            touch_loss = error.mean()
            self.optim_touch.zero_grad(set_to_none=True)
            touch_loss.backward()
            self.optim_touch.step()
            curious = {"intrinsic": self.cfg.curiosity.scale * surprise.mean(),
                       "touch": touch_loss.detach()}
        losses = self.update_critic(z, next_z, action, next_x, reward, done)
        if self.cfg.sac.critic_grad_to_encoder:
            self.latent.zero_grad(set_to_none=True)  # posterior grads are not the critic's to use
        n_demo = int(batch.get(DEMO_WINDOWS, 0))
        demo_action = action[-n_demo:] if self.cfg.sac.bc_weight > 0 and n_demo else None
        losses |= self.update_actor(z, x, demo_action)
        soft_update(self.critic_target, self.critic, self.cfg.sac.tau)
        self.steps["sac"] += 1
        return self._floats(losses | curious)

    # -- the alignment step ----------------------------------------------------------------

    def update_alignment(self, misaligned: Mapping[str, np.ndarray],
                         aligned: Mapping[str, np.ndarray] | None = None) -> dict[str, float]:
        """The alignment step; only the encoder receives gradient. "shared": BCE(align logit,
        0) on the misaligned pairs, with the model's Adam. "own": BCE against 0 on the first
        ceil(B/2) misaligned windows and against 1 on the last floor(B/2) windows of
        `aligned` (the model batch), the same frame count, with the step's own Adam."""
        if not self.cfg.alignment_loss:
            return {}
        b = self.to_device(misaligned)
        rgb, wrench = b["rgb"], b["wrench"]
        optim = self.optim_model  # holds the encoder; parameters without a gradient are skipped
        target = torch.zeros(rgb.shape[:2], device=self.device)
        if self.optim_align is not None:
            if aligned is None:
                raise ValueError('alignment_step "own" needs the aligned (model) batch')
            keep = (rgb.shape[0] + 1) // 2
            # only the half it uses goes to the device (the model step checked the batch)
            a = {k: torch.from_numpy(np.ascontiguousarray(aligned[k][keep:])).to(self.device)
                 for k in ("rgb", "wrench")}
            rgb = torch.cat([rgb[:keep], a["rgb"]])
            wrench = torch.cat([wrench[:keep], a["wrench"]])
            target[keep:] = 1.0
            optim = self.optim_align
        rgb = rgb.reshape(-1, *IMAGE_SHAPE)
        wrench = wrench.reshape(-1, WRENCH_DIM)
        target = target.reshape(-1)
        n = rgb.shape[0]
        optim.zero_grad(set_to_none=True)
        loss = torch.zeros((), device=self.device)
        # mean BCE over all frames = sum over chunks of (chunk's BCE sum / n): gradients are
        # accumulated chunk by chunk (cache-sized pieces on the CPU), the same gradient.
        for piece in self._chunks(n):
            logit = self.encode(rgb[piece], wrench[piece]).align_logit
            part = F.binary_cross_entropy_with_logits(logit, target[piece], reduction="sum") / n
            part.backward()
            loss += part.detach()
        optim.step()
        self.steps["alignment"] += 1
        return self._floats({"align": loss})

    @torch.no_grad()
    def align_logits(self, rgb: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        """The alignment head's logit of each (image, wrench) pair (numpy, the leading shape),
        with the encoder in eval mode (no dropout, no draw from torch's RNG) and its mode
        restored after. A diagnostic: no gradient, no step."""
        training = self.encoder.training
        self.encoder.eval()
        try:
            out = self.encode(torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device),
                              torch.from_numpy(np.ascontiguousarray(wrench)).to(self.device))
        finally:
            self.encoder.train(training)
        return out.align_logit.float().cpu().numpy()

    def alignment_auc(self, aligned: Mapping[str, np.ndarray],
                      misaligned: Mapping[str, np.ndarray]) -> float | None:
        """ROC AUC of the alignment head's logit, the frames of `aligned` (a model batch)
        against those of `misaligned` (0.5: chance); None without an alignment loss."""
        if not self.cfg.alignment_loss:
            return None
        return roc_auc(*(self.align_logits(b["rgb"], b["wrench"]) for b in (aligned, misaligned)))

    # -- one SLAC iteration -----------------------------------------------------------------

    def iteration(
        self,
        model_batch: Mapping[str, np.ndarray],
        sac_batch: Mapping[str, np.ndarray],
        misaligned_batch: Mapping[str, np.ndarray] | None = None,
    ) -> dict[str, float]:
        """Model, SAC and alignment steps; losses as 'model/...', 'sac/...', 'alignment/...'
        and the seconds each part took as 'time/...'."""
        out: dict[str, float] = {}
        parts = [("model", self.update_model, (model_batch,)),
                 ("sac", self.update_sac, (sac_batch,))]
        if misaligned_batch is not None and self.cfg.alignment_loss:
            parts.append(("alignment", self.update_alignment, (misaligned_batch, model_batch)))
        for name, update, batches in parts:
            start = time.perf_counter()
            losses = update(*batches)
            self._sync()
            out[f"time/{name}_s"] = time.perf_counter() - start
            out |= {f"{name}/{k}": v for k, v in losses.items()}
        return out

    # -- diagnostics ------------------------------------------------------------------------

    @torch.no_grad()
    def reconstruct(
        self, rgb: np.ndarray, wrench: np.ndarray, action: np.ndarray,
        generator: torch.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Windows rgb (W, S+1, 3, 84, 84), wrench (W, S+1, 6), action (W, S, A) filtered
        through the posterior and decoded: float images in [0, 1] of the rgb's shape and the
        z1 posterior means (W, S+1, z1). The encoder runs in eval mode (PoE: its mean)."""
        was_training = self.encoder.training
        self.encoder.eval()
        try:
            feature = self.encode(torch.from_numpy(rgb).to(self.device),
                                  torch.from_numpy(wrench).to(self.device)).feature
            z1_mean, _, z1, z2 = self.latent.sample_posterior(
                feature, torch.from_numpy(action).to(self.device), generator or self.generator
            )
            images = self.latent.decoder(torch.cat([z1, z2], dim=-1)).float().clamp(0.0, 1.0)
        finally:
            self.encoder.train(was_training)
        return images.contiguous().cpu().numpy(), z1_mean.cpu().numpy()

    # -- checkpoints and weights ------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything a checkpoint needs; tensors, ints and floats only (weights_only-safe)."""
        state: dict[str, Any] = {name: net.state_dict() for name, net in self.networks.items()}
        state |= {name: opt.state_dict() for name, opt in self.optimisers.items()}
        state["log_alpha"] = self.log_alpha.detach().clone()
        state["steps"] = dict(self.steps)
        state["generator"] = self.generator.get_state()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Inverse of `state_dict`; raises ValueError when a part is missing."""
        needed = [*self.networks, *self.optimisers, "log_alpha", "steps", "generator"]
        missing = [k for k in needed if k not in state]
        if missing:
            raise ValueError(f"agent state lacks {missing}")
        for name, net in self.networks.items():
            try:
                net.load_state_dict(state[name])
            except RuntimeError as exc:  # another config, or a checkpoint of an older version
                raise ValueError(f"the checkpoint's {name} does not fit this agent: {exc}") from exc
        for name, opt in self.optimisers.items():
            try:
                opt.load_state_dict(state[name])
            except ValueError as exc:  # e.g. the two model groups of the removed encoder lr
                raise ValueError(f"the checkpoint's {name} does not fit this agent: {exc}") from exc
        for group in self.optim_model.param_groups:  # the configured lr holds on resume
            group["lr"] = self.cfg.latent.lr
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"].to(self.device))
        self.steps = {k: int(v) for k, v in state["steps"].items()}
        self._set_generator_state(state["generator"])

    def _set_generator_state(self, saved: Tensor) -> None:
        """Restore the sampling generator; a state saved on another kind of device (a CPU
        generator's 5056 bytes, a CUDA one's 16) cannot be restored: reseed from the seed and
        the step count instead, so a CUDA-trained checkpoint loads on the CPU and back."""
        saved = saved.cpu()
        try:
            self.generator.set_state(saved)
        except RuntimeError:
            warnings.warn(
                f"the checkpoint's random generator state ({saved.numel()} bytes) was saved on "
                f"another device kind than {self.device.type}; reseeding it", stacklevel=3)
            self.generator.manual_seed(self.cfg.seed + sum(self.steps.values()))

    def actor_weights(self) -> dict[str, Tensor]:
        """What actors need, as 'encoder.*' and 'actor.*' fp32 CPU tensors (Policy.load_weights)."""
        weights = {}
        for prefix, net in (("encoder", self.encoder), ("actor", self.actor)):
            for name, t in net.state_dict().items():
                weights[f"{prefix}.{name}"] = t.detach().to("cpu", copy=True).contiguous()
        return weights

    def parameter_counts(self) -> dict[str, int]:
        """Trainable parameters per network (the target critic counted apart)."""
        counts = {name: sum(p.numel() for p in net.parameters())
                  for name, net in self.networks.items()}
        counts["total_trained"] = sum(v for k, v in counts.items() if k != "critic_target")
        return counts
