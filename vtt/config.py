"""Dataclass configs and named presets for the fusion models and the SLAC agent, and the
learner's schedule (`ScheduleConfig`: budget, phases, publication, checkpoint and evaluation
cadence). Nothing here loads torch, so a run's configs can be built without it
(`services/run_spec.py`, `vtt up`'s supervisor).

Every field has a default that works; a preset is a function of overrides:

    cfg = preset("cpu", fusion={"name": "concat"}, sac={"batch_size": 64})

`preset(name, **overrides)` accepts nested dicts (or dataclass instances) per section and
plain values for top-level fields; unknown keys raise `ValueError` naming the field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

FUSIONS = ("vtt", "concat", "poe", "mult")


@dataclass
class FusionConfig:
    """The visuo-tactile encoder: image (3x84x84 uint8) + wrench (6) -> feature."""

    name: str = "vtt"  # one of FUSIONS
    image_size: int = 84  # square RGB input, pixels
    patch_size: int = 14  # Conv2d patching kernel = stride: 84/14 = 6x6 = 36 image tokens
    embed_dim: int = 384  # token width d
    depth: int = 6  # N transformer blocks
    num_heads: int = 8  # h attention heads
    mlp_ratio: float = 4.0  # hidden width of each block's MLP, as a multiple of d
    compression: int = 12  # c: per-token compression d -> d/c before the feature MLP
    feature_dim: int = 288  # size of the latent feature the SLAC model consumes
    compress_hidden: int = 640  # hidden width of the MLP from compressed tokens to the feature
    wrench_scale: float = 50.0  # wrench is divided by this before the tactile Linear
    dropout: float = 0.0
    cnn_channels: int = 16  # concat / poe image CNN base width (reference: 16 -> 256-d image)
    # VTT and MulT: the patch embedding sees the image in [-1, 1] (False: [0, 1], as the
    # reference); concat and poe always see [0, 1] (vtt/models/tokens.py TokenFusion).
    center_patches: bool = True
    # VTT and MulT: the patch embedding's xavier init counts its fan-out as a Linear's
    # ("linear": d, as ViT/MAE) or as a convolution's ("conv": d * patch_size**2, the
    # reference's `xavier_uniform_` on the Conv2d, ~4.6x smaller weights at 14x14 patches).
    # The feature's spread across frames at init is 2-3x the "conv" one's, and the latent
    # model leaves the mean-image plateau earlier on 2 of 3 seeds (docs/RESULTS.md).
    patch_init: str = "linear"


@dataclass
class LatentConfig:
    """The SLAC sequential latent variable model."""

    z1_dim: int = 32
    z2_dim: int = 256
    hidden: int = 256  # width of the 2-layer MLP Gaussians
    decoder_channels: int = 256  # width of the transposed-conv image decoder's first layer
    image_std: float = 0.316227766  # fixed decoder std, sqrt(0.1)
    lr: float = 1e-4  # the model step's, for the fusion encoder and the latent model
    batch_size: int = 32


@dataclass
class SACConfig:
    """Soft actor-critic on the latent state."""

    hidden: int = 256
    lr: float = 3e-4
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    init_alpha: float = 0.1  # initial temperature (the reference starts at 1.0); learned
    # > 0: the actor's loss adds bc_weight x the mean squared error between its deterministic
    # action tanh(mu(x)) and the demonstrated action, on the SAC batch's demonstration
    # windows (a batch's DEMO_WINDOWS; none without --demos), as TD3+BC / DDPGfD's BC term
    bc_weight: float = 0.0
    # False (default, as the reference code): the SAC batch is encoded once under no_grad;
    # True (as the paper says): the critic loss also trains the fusion encoder.
    critic_grad_to_encoder: bool = False


@dataclass
class CuriosityConfig:
    """Touch curiosity (vtt/models/curiosity.py): SAC's reward gets `scale` x the surprise of
    the next wrench under a predictor from z_t and a_t; the reward model still fits the task's
    reward alone. 0 (default): off, no predictor is built."""

    scale: float = 0.0
    hidden: int = 128
    lr: float = 1e-3
    clip: float = 5.0  # the surprise's bound (mean squared error of the scaled wrench)


@dataclass
class AgentConfig:
    """Everything the learner and the actor-side policy need to build the agent."""

    fusion: FusionConfig = field(default_factory=FusionConfig)
    latent: LatentConfig = field(default_factory=LatentConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    curiosity: CuriosityConfig = field(default_factory=CuriosityConfig)
    action_dim: int = 3
    seq_len: int = 8  # S: frames of history; windows hold S+1 frames
    contact_loss: bool = True  # ablation: BCE on the contact token
    alignment_loss: bool = True  # ablation: BCE on the alignment token (and the misaligned step)
    # "shared" (the reference's): the aligned frames' BCE in the model step, the misaligned
    # pairs' in a step of the model's Adam; "own": the model step leaves the alignment token
    # out, and the alignment step takes a balanced BCE (half aligned frames of the model
    # batch, half misaligned pairs) with an Adam of its own on the encoder
    alignment_step: str = "shared"
    device: str = "auto"  # "auto" picks CUDA when present, else "cpu"
    bf16: bool = False  # bfloat16 autocast of encoder + decoder (and the Policy); losses fp32
    # CPU only: frames per encoder call where a step can split its frames (the no-grad SAC
    # encode, the alignment step); small chunks stay in cache. 0: all frames in one call.
    encode_chunk: int = 128
    seed: int = 0


def _paper() -> AgentConfig:
    return AgentConfig()


def _real() -> AgentConfig:
    cfg = AgentConfig()
    cfg.fusion.embed_dim = 128
    cfg.fusion.compression = 4
    return cfg


def _cpu() -> AgentConfig:
    cfg = AgentConfig()
    cfg.fusion.embed_dim = 64
    cfg.fusion.depth = 2
    cfg.fusion.num_heads = 4
    cfg.fusion.compression = 4
    cfg.fusion.feature_dim = 64
    cfg.fusion.compress_hidden = 128
    cfg.fusion.cnn_channels = 8
    cfg.latent.z2_dim = 64
    cfg.latent.hidden = 128
    cfg.latent.decoder_channels = 64
    cfg.sac.hidden = 128
    cfg.sac.batch_size = 64
    # 10x the reference's 1e-4: at 1e-4 the first reach run's model stayed on the mean-image
    # plateau for all of its 3,865 model steps; at 1e-3 `vtt bench representation` leaves it
    # within a few hundred (docs/RESULTS.md "Representation"). A CPU run affords thousands of
    # model steps, not the reference's 100k of pre-training.
    cfg.latent.lr = 1e-3
    return cfg


def _tiny() -> AgentConfig:
    """The cpu preset shrunk until an update takes milliseconds: for tests and benches of the
    machinery, not for learning."""
    cfg = _cpu()
    cfg.fusion.embed_dim = 32
    cfg.fusion.depth = 1
    cfg.fusion.num_heads = 2
    cfg.fusion.feature_dim = 32
    cfg.fusion.compress_hidden = 32
    cfg.latent.z2_dim = 32
    cfg.latent.hidden = 64
    cfg.latent.decoder_channels = 32
    cfg.latent.batch_size = 8
    cfg.sac.hidden = 64
    cfg.sac.batch_size = 8
    return cfg


PRESETS = {"paper": _paper, "real": _real, "cpu": _cpu, "tiny": _tiny}


def iteration_batches(cfg: AgentConfig) -> dict[str, int]:
    """The batches one SLAC iteration samples, by sample kind, and their sizes in windows: the
    model batch, the SAC batch and the misaligned pairs (none without the alignment loss)."""
    sizes = {"model": cfg.latent.batch_size, "sac": cfg.sac.batch_size}
    if cfg.alignment_loss:
        sizes["misaligned"] = cfg.latent.batch_size
    return sizes


def _typed(value: Any, type_name: str, name: str) -> Any:
    """`value` as the field's declared type (an int is a float too); ValueError otherwise."""
    ok = {
        "bool": isinstance(value, bool),
        "int": isinstance(value, int) and not isinstance(value, bool),
        "float": isinstance(value, (int, float)) and not isinstance(value, bool),
        "str": isinstance(value, str),
    }.get(type_name, True)  # other annotations (the nested configs) are checked where used
    if not ok:
        raise ValueError(f"config field {name} takes {type_name}, got {value!r}")
    return float(value) if type_name == "float" else value


def _apply(obj: Any, overrides: dict[str, Any], where: str) -> Any:
    names = {f.name: f for f in dataclasses.fields(obj)}
    for key, value in overrides.items():
        if key not in names:
            raise ValueError(f"unknown config field {where}{key}; known: "
                             f"{', '.join(sorted(names))}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ValueError(f"config field {where}{key} is a section: set one of its "
                                 f"fields, e.g. {where}{key}.{dataclasses.fields(current)[0].name}")
            _apply(current, value, f"{where}{key}.")
        else:
            setattr(obj, key, _typed(value, str(names[key].type), f"{where}{key}"))
    return obj


def preset(name: str = "cpu", **overrides: Any) -> AgentConfig:
    """Return a fresh AgentConfig of the named preset with `overrides` applied."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    cfg = PRESETS[name]()
    _apply(cfg, overrides, "")
    if cfg.fusion.name not in FUSIONS:
        raise ValueError(f"unknown fusion {cfg.fusion.name!r}; choose one of {FUSIONS}")
    return cfg


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, JSON/msgpack-serialisable dict of a config."""
    return dataclasses.asdict(cfg)


def from_dict(data: dict[str, Any]) -> AgentConfig:
    """Inverse of `to_dict` for AgentConfig (unknown keys raise: a config of the removed
    feature norm, `fusion.feature_norm*` or `latent.encoder_lr`, does not load). A config
    saved before `center_patches` existed describes token fusions that see [0, 1] images, and
    one saved before `patch_init` existed the reference's "conv" init."""
    fusion = data.get("fusion")
    if isinstance(fusion, dict):
        defaults = {"center_patches": False, "patch_init": "conv"}
        data = {**data, "fusion": {**defaults, **fusion}}
    return _apply(AgentConfig(), data, "")


@dataclass
class ScheduleConfig:
    """The SLAC learner's schedule (`vtt.learning.learner.SlacLearner`)."""

    task: str = "reach"  # the evaluation env's task (actors choose their own)
    run_dir: str = "runs/default"  # checkpoints/, eval.csv, eval.png, train.csv
    min_env_steps: int = 1000  # initial collection before any update
    pretrain_updates: int = 100  # model (+ alignment) steps before the SLAC schedule
    env_steps: int = 20_000  # budget: stop once the replay has inserted this many steps
    max_updates: int | None = None  # or after this many SLAC iterations
    publish_every: int = 10  # iterations between weight publications
    checkpoint_every: int = 200  # iterations between checkpoints
    train_log_every: int = 20  # updates averaged into one row of train.csv
    eval_every_steps: int = 2000  # env steps between evaluations (0: only at the end)
    eval_episodes: int = 5
    eval_seed: int = 10_000
    eval_workers: int = 2  # evaluation envs in worker processes, stepped in parallel
    video_episodes: int = 2  # the first episodes of each evaluation as mp4 (videos/); 0: none
    tensorboard: bool = True  # TensorBoard events in run_dir (vtt.learning.events)
    resume: bool = False  # continue from run_dir/checkpoints/latest.pt
    env_overrides: dict = field(default_factory=dict)  # the eval env's options (--env-set)

    def __post_init__(self) -> None:
        for name in ("publish_every", "checkpoint_every", "eval_episodes", "eval_workers",
                     "train_log_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{type(self).__name__}.{name} must be >= 1, got "
                                 f"{getattr(self, name)}")
        for name in ("min_env_steps", "pretrain_updates", "env_steps", "eval_every_steps",
                     "video_episodes"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{type(self).__name__}.{name} must be >= 0, got "
                                 f"{getattr(self, name)}")
