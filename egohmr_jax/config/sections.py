"""The project's configuration schema: one frozen dataclass per section, plain data only.

Every section is data: field types (enumerations as ``Literal`` types, bounds as
``Annotated[..., Range(...)]``), defaults, and the checks that relate fields of one section.
Nothing here imports the modules that use a section, so ``egohmr config`` runs without JAX;
the modules implementing each enumeration keep their own tuple (``diffusion.SCHEDULE_KINDS``,
...) and tests/test_config_kinds.py asserts that each equals its ``Literal`` here.

Checks across sections (a fixed blend weight without the local branch, ...) live in
`egohmr_jax.config.files.validate`.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, ClassVar, Literal

from .schema import Range, check_fields

__all__ = [
    "AugmentConfig",
    "BodyConfig",
    "Config",
    "DataConfig",
    "EvalConfig",
    "LossConfig",
    "ModelConfig",
    "RenderConfig",
    "SynthConfig",
    "TrainConfig",
]

PositiveInt = Annotated[int, Range(1)]
NonNegativeInt = Annotated[int, Range(0)]
PositiveFloat = Annotated[float, Range(0, low_open=True)]
NonNegativeFloat = Annotated[float, Range(0)]
UnitInterval = Annotated[float, Range(0, 1)]

DatasetName = Literal["synthetic", "egopw", "echp", "globalegomocap", "mo2cap2"]
Normalization = Literal["minmax", "imagenet"]
GlobalEgoMocapLayout = Literal["release", "repackaged"]
ECHPLayout = Literal["release", "project"]
ScheduleKind = Literal["paper", "linear", "cosine"]
VarianceKind = Literal["beta", "posterior", "authors"]
NormKind = Literal["group", "batch", "none"]
ConvImpl = Literal["auto", "xla", "matmul", "matmul1x1", "matmul_small", "matmul_wgrad"]
NormImpl = Literal["flax", "fused"]
KernelGrads = Literal["stacked", "per_step"]
ComputeDtype = Literal["float32", "bfloat16", "float16", "float64"]
TrainComputeDtype = Literal["float32", "bfloat16"]
ReweightKind = Literal["learned", "fixed"]
HeadKind = Literal["diffusion", "regression"]
PredictionKind = Literal["eps", "x0"]
OptimizerName = Literal["adamw", "adam"]
OptimizerLayout = Literal["per_leaf", "flat"]
LRScheduleKind = Literal["constant", "cosine"]
FeetKind = Literal["joints", "toes"]
Gender = Literal["neutral", "male", "female"]

#: the datasets of the paper, which need ``data.root`` and a real SMPL file.
PAPER_DATASETS = ("egopw", "echp", "globalegomocap", "mo2cap2")
SPLIT_ROLES = ("train", "val", "test")


class _Section:
    """Type-checks every field on construction, so a section built in Python is as strict as
    one read from YAML (the YAML path names the dotted key before this runs)."""

    section: ClassVar[str]

    def __post_init__(self):
        check_fields(self, self.section)


@dataclasses.dataclass(frozen=True)
class ModelConfig(_Section):
    """Every size and switch of the network. Defaults are the paper-size model.

    Encoders: ResNet ``encoder_stage_sizes`` / ``encoder_width`` (ResNet-50: (3, 4, 6, 3), 64),
    features 32 * width; ``encoder_dtype`` the encoders' compute dtype (superseded by
    ``train.compute_dtype``, the one precision knob: kept so older run configs load, it must be
    float32 or equal to ``train.compute_dtype``, see nets.egohmr.resolve_compute_dtype); ``encoder_conv`` how
    convolutions are computed (see nets.resnet.ResNet.conv_impl: the same function and
    parameters; "matmul1x1" trains ResNet-50 1.5x faster than "xla" on CPU; "auto", the
    default, is "matmul" for bfloat16 on CPU, "matmul_wgrad" (XLA's convolutions with the weight
    gradients as matmuls, nets.conv) for float32 on CPU and "matmul1x1" elsewhere,
    docs/benchmarks.md);
    ``encoder_norm`` how BatchNorm and the ReLU and residual sum after it are differentiated
    (see nets.resnet.ResNet.norm_impl: "fused", the default, one hand-written VJP; "flax",
    ``nn.BatchNorm`` under autodiff; the same variables and float32 forward).
    Denoiser: projections pose/feature/time = 512/1024/512 concatenated to ``denoiser_width``
    (must equal their sum, 2048), sinusoid of ``time_embed`` channels through ``time_hidden``,
    ``num_stages`` residual blocks with ``norm``, ``num_groups``, ``dropout``;
    ``denoiser_weight_grads`` how training differentiates the denoisers' dense kernels through
    the T-step reverse chain: "stacked", the default, forms each kernel's gradient as one
    product over the steps (nets.stacked_grads), "per_step" as T products added up (autodiff
    as written); the same gradient up to float rounding.
    Diffusion: ``num_steps`` T, ``schedule`` (see egohmr_jax.diffusion), ``beta_start`` /
    ``beta_end`` (linear only), ``variance``, ``final_noise`` and ``clip_denoised`` (0: Eq. 7
    as printed; c > 0: each step's clean-pose estimate clipped to [-c, c], see
    diffusion.reverse_step; needed by schedules whose alpha_bar_T is near 0), and
    ``prediction``: what the denoiser outputs, "eps" (the noise, the paper's Eq. 6) or "x0"
    (the clean latent; the chain turns it into the equivalent noise, and the denoising loss
    becomes the mean squared error of the clean latent).
    Heads: ``head_hidden`` for R and S, ``num_betas``.
    Ablations: ``use_local_branch`` False is "w/o D_l" (no zoom encoder, no local branch, w = 0);
    ``reweight`` "fixed" is "w/o R" (w = ``fixed_weight`` everywhere a zoom image is given);
    ``head`` "regression" replaces both diffusion models by RegressionHead (direct regression,
    ``regression_width`` / ``regression_stages``), the non-diffusion baseline.
    """

    section: ClassVar[str] = "model"

    encoder_stage_sizes: tuple[PositiveInt, ...] = (3, 4, 6, 3)
    encoder_width: PositiveInt = 64
    encoder_dtype: ComputeDtype = "float32"
    encoder_conv: ConvImpl = "auto"
    encoder_norm: NormImpl = "fused"

    pose_proj: PositiveInt = 512
    feature_proj: PositiveInt = 1024
    time_embed: PositiveInt = 128
    time_hidden: PositiveInt = 512
    time_proj: PositiveInt = 512
    denoiser_width: PositiveInt = 2048
    num_stages: NonNegativeInt = 3
    norm: NormKind = "group"
    num_groups: PositiveInt = 8
    dropout: Annotated[float, Range(0, 1, high_open=True)] = 0.2
    learned_time_table: bool = False
    denoiser_weight_grads: KernelGrads = "stacked"

    num_steps: PositiveInt = 10
    schedule: ScheduleKind = "paper"
    beta_start: UnitInterval = 1e-4
    beta_end: UnitInterval = 0.02
    variance: VarianceKind = "beta"
    final_noise: bool = True
    clip_denoised: NonNegativeFloat = 0.0
    prediction: PredictionKind = "eps"

    head_hidden: PositiveInt = 1024
    num_betas: Annotated[int, Range(1, 300)] = 10

    use_local_branch: bool = True
    reweight: ReweightKind = "learned"
    fixed_weight: UnitInterval = 0.5
    head: HeadKind = "diffusion"
    regression_width: PositiveInt = 1024
    regression_stages: NonNegativeInt = 2

    def __post_init__(self):
        super().__post_init__()
        if self.pose_proj + self.feature_proj + self.time_proj != self.denoiser_width:
            raise ValueError(
                "model.denoiser_width must equal pose_proj + feature_proj + time_proj "
                f"({self.pose_proj} + {self.feature_proj} + {self.time_proj}); got {self.denoiser_width}"
            )

    @property
    def feature_dim(self) -> int:
        """Width of the encoder features (2048 for ResNet-50)."""
        return 4 * self.encoder_width * 2 ** (len(self.encoder_stage_sizes) - 1)

    @classmethod
    def tiny(cls, **overrides) -> "ModelConfig":
        """A few-thousand-parameter variant of the same code for tests and smoke runs."""
        sizes = dict(
            encoder_stage_sizes=(1, 1, 1, 1),
            encoder_width=8,
            pose_proj=16,
            feature_proj=32,
            time_embed=16,
            time_hidden=16,
            time_proj=16,
            denoiser_width=64,
            num_stages=1,
            head_hidden=32,
            regression_width=64,
            regression_stages=1,
        )
        sizes.update(overrides)
        return cls(**sizes)


@dataclasses.dataclass(frozen=True)
class LossConfig(_Section):
    """Loss weights (defaults: the authors' official config, docs/references.md) and switches.

    ``use_local_diffusion_loss`` False is the "w/o L_l^diff" ablation; ``use_param_loss``
    False is "w/o L^pm" (drops global-orient, body-pose and betas terms). ``joints`` weights
    an optional root-relative 3D-joint MSE through the SMPL joints-only path (off: 0).
    ``target_noise_std``: std of the noise `losses.diffusion_target` adds to the 6D targets.
    """

    section: ClassVar[str] = "loss"

    noise_full: NonNegativeFloat = 1e-2
    noise_local: NonNegativeFloat = 1e-2
    orthonormal_full: NonNegativeFloat = 0.1
    orthonormal_local: NonNegativeFloat = 0.1
    global_orient: NonNegativeFloat = 1e-3
    body_pose: NonNegativeFloat = 1e-3
    betas: NonNegativeFloat = 5e-4
    adversarial: NonNegativeFloat = 5e-4
    joints: NonNegativeFloat = 0.0
    target_noise_std: NonNegativeFloat = 0.005
    use_local_diffusion_loss: bool = True
    use_param_loss: bool = True


@dataclasses.dataclass(frozen=True)
class AugmentConfig(_Section):
    """Training-time colour jitter (torchvision ColorJitter semantics, see data/transforms.py).

    ``brightness_contrast_after_minmax``: with ``data.normalize: minmax`` a brightness or
    contrast change before the per-image min-max normalisation is undone by it (affine in,
    affine out), so those two jitters do nothing but clip. True applies them to the
    normalised images instead, where they change what the network sees. False (default)
    keeps the earlier behaviour, so runs and the demo stay bit-identical.
    """

    section: ClassVar[str] = "data.augment"

    color_jitter: bool = True
    brightness: NonNegativeFloat = 0.2
    contrast: NonNegativeFloat = 0.2
    saturation: NonNegativeFloat = 0.2
    hue: Annotated[float, Range(0, 0.5)] = 0.02
    brightness_contrast_after_minmax: bool = False

    def jitter_kwargs(self) -> dict | None:
        if not self.color_jitter:
            return None
        return dict(brightness=self.brightness, contrast=self.contrast,
                    saturation=self.saturation, hue=self.hue)


@dataclasses.dataclass(frozen=True)
class DataConfig(_Section):
    """Where the data is and how frames become network inputs.

    Fields:
      dataset: which reader (egohmr_jax.data.readers).
      root: dataset root folder (layouts in each reader's module docstring).
      train_split, val_split, test_split: split names passed to the reader for each role.
      weak_labels: weak-label file or folder (.npz from `convert_pare`, a .mat, or a folder of
        per-frame .mat files), or None for the dataset's own / no weak labels.
      calibration: fisheye calibration JSON (EgoPW/OCamCalib layout) or None.
      use_pseudo_gt: EgoPW only: put its pseudo labels (`optimized_local_pose`) into the
        records' ground truth, so an EgoPW split can be scored (they are not real ground truth).
      globalegomocap_layout: "release" (the files as released: <seq>/<name>.pkl and the
        evaluated image windows) or "repackaged" (<seq>/gt.pkl, one label per image).
      echp_layout: "release" (the authors' per-frame .mat files: Info_vicon/, Info/,
        shape_info/) or "project" (this project's earlier <split>/<subject>/<sequence>/ folders).
      image_size, zoom_size, zoom_fraction: full image side, zoom image side, and the centre
        fraction of the full image the zoom covers (paper: 384, 56, 0.5 -> 192/384).
      normalize: "minmax" (paper) or "imagenet" (with pretrained ImageNet weights).
      augment: colour jitter settings (used only where the loader is asked to augment).
      worker_count: grain worker processes (0 = load in the main process).
      skip_bad_frames: False: a missing/corrupt image is an error naming the file; True: such
        frames are skipped, counted and reported.
      reduced_decode: the real-data readers decode each frame at half resolution
        (cv2.IMREAD_REDUCED_COLOR_2) when its half-size central square is still >= image_size
        (1280 x 1024 -> 512 px square for 384 px), else at full resolution. About 2x the
        frames/s of the input pipeline; the 384 / 56 px inputs change by about one grey level
        (docs/benchmarks.md, "Input pipeline"). False (default) keeps every decode exact.
      seed: base seed of shuffling and augmentation.
    """

    section: ClassVar[str] = "data"

    dataset: DatasetName = "synthetic"
    root: str = ""
    train_split: str = "train"
    val_split: str = "val"
    test_split: str = "test"
    weak_labels: str | None = None
    calibration: str | None = None
    use_pseudo_gt: bool = False
    globalegomocap_layout: GlobalEgoMocapLayout = "release"
    echp_layout: ECHPLayout = "release"
    image_size: PositiveInt = 384
    zoom_size: PositiveInt = 56
    zoom_fraction: Annotated[float, Range(0, 1, low_open=True)] = 0.5
    normalize: Normalization = "minmax"
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)
    worker_count: NonNegativeInt = 0
    skip_bad_frames: bool = False
    reduced_decode: bool = False
    seed: int = 0

    def split(self, role: str) -> str:
        """The split name configured for a role ("train", "val" or "test")."""
        if role not in SPLIT_ROLES:
            raise ValueError(f"split role must be one of {SPLIT_ROLES}, got {role!r}")
        return getattr(self, f"{role}_split")


@dataclasses.dataclass(frozen=True)
class TrainConfig(_Section):
    """The `train` section of the config.

    Defaults follow the authors' official config (docs/references.md): AdamW, lr 1e-4, weight
    decay 1e-4 for generator and discriminator, generator gradients clipped at global norm 1.0,
    batch 64, 20 epochs.
    """

    section: ClassVar[str] = "train"

    batch_size: PositiveInt = 64             # global batch (split over the 'data' mesh axis)
    epochs: PositiveFloat = 20.0             # used when num_steps is None
    num_steps: PositiveInt | None = None     # total optimiser steps; overrides epochs when set
    optimizer: OptimizerName = "adamw"
    learning_rate: PositiveFloat = 1e-4
    lr_schedule: LRScheduleKind = "constant"  # generator and discriminator
    warmup_steps: NonNegativeInt = 0         # linear warm-up from 0 (cosine schedule only)
    lr_decay_steps: PositiveInt | None = None  # cosine: steps to decay over; None = the run's total
    weight_decay: NonNegativeFloat = 1e-4    # AdamW only
    grad_clip: NonNegativeFloat | None = 1.0  # generator global-norm clip; None or 0 = off
    disc_learning_rate: PositiveFloat = 1e-4
    disc_weight_decay: NonNegativeFloat = 1e-4
    disc_grad_clip: NonNegativeFloat | None = None
    # How the optimiser moments are laid out: "per_leaf" (one array per parameter, as the
    # parameters) or "flat" (optax.flatten: one vector; fewer HLO ops, so a faster compile,
    # but every step copies the gradients and parameters into it). Checkpoints of either
    # layout resume in the other.
    optimizer_layout: OptimizerLayout = "per_leaf"
    use_discriminator: bool = True           # False: no adversarial term, no discriminator update
    seed: int = 0
    max_nonfinite: PositiveInt = 10          # stop after this many non-finite steps in a row
    log_every: PositiveInt = 10              # steps between metrics.jsonl / TensorBoard rows
    val_every: NonNegativeInt = 500          # steps between validation runs; 0 = off
    val_num_samples: PositiveInt = 2         # K for periodic validation
    val_max_frames: PositiveInt = 64         # frames of the val split used by periodic validation
    checkpoint_every: PositiveInt = 500      # steps between checkpoints (the last step is always saved)
    keep_checkpoints: PositiveInt = 3
    async_checkpoint: bool = True
    distributed: bool = False                # call jax.distributed.initialize() before touching devices
    num_devices: PositiveInt | None = None   # devices on the 'data' axis; None = all
    # ImageNet ResNet weights for both encoders, from `egohmr convert-weights` (the paper
    # starts from ImageNet); None trains the encoders from scratch.
    pretrained_encoder: str | None = None
    # Matmul/convolution precision of the encoders and denoisers: "bfloat16" is mixed precision
    # (bf16 operands, float32 accumulation; float32 params, optimiser state, BatchNorm
    # statistics, heads, losses and diffusion arithmetic; no loss scaling). A model built with
    # nets.egohmr.build_model(cfg) evaluates and predicts in the run's saved value; see
    # nets.egohmr.EgoHMR.compute_dtype.
    compute_dtype: TrainComputeDtype = "float32"


@dataclasses.dataclass(frozen=True)
class EvalConfig(_Section):
    """The `eval` section of the config."""

    section: ClassVar[str] = "eval"

    num_samples: PositiveInt = 10          # K poses sampled per image; errors averaged over them (paper)
    seed: int = 0                          # the K sample keys come from this seed
    batch_size: PositiveInt = 16
    feet: FeetKind = "joints"              # Mo2Cap2 feet: SMPL foot joints | toe vertices (EgoHMR code)
    max_frames: PositiveInt | None = None  # evaluate only the first N frames of the split
    checkpoint_step: NonNegativeInt | None = None  # None = latest valid checkpoint
    pck_threshold_mm: PositiveFloat = 150.0  # 3D PCK: joints within this after PA alignment (MPI-INF-3DHP)


@dataclasses.dataclass(frozen=True)
class RenderConfig(_Section):
    """Appearance ranges of the synthetic frames; each frame draws uniformly from each
    (lo, hi) range. blur_sigma_px and noise_std are at a 256-pixel frame and scale with
    frame_size."""

    section: ClassVar[str] = "synth.render"

    blur_sigma_px: tuple[NonNegativeFloat, NonNegativeFloat] = (0.3, 1.0)
    noise_std: tuple[NonNegativeFloat, NonNegativeFloat] = (1.0, 5.0)  # 0-255 units
    ambient: tuple[UnitInterval, UnitInterval] = (0.25, 0.5)
    exposure: tuple[PositiveFloat, PositiveFloat] = (0.8, 1.15)
    vignetting: UnitInterval = 0.35
    supersample: PositiveInt = 2  # render at this multiple and downsample (antialiasing)
    jpeg_quality: Annotated[int, Range(1, 100)] = 92


@dataclasses.dataclass(frozen=True)
class SynthConfig(_Section):
    """Configuration of the synthetic benchmark (egohmr_jax.data.synthetic.generate).

    camera: a ``camera_to_dict`` dict of the full sensor (default: the real EgoPW rig's
      1280x1024 OCamCalib fisheye, ``camera.egopw_camera()``, 112 degrees off axis at its
      image circle); frames are its central square crop resized to frame_size, the view the
      standard transforms give of a real 1280x1024 frame.
    rig_offset_m: the lens in the head joint's frame (x left, y up, z forward), metres: on a
      cap brim about 8 cm in front of the forehead (the procedural head's forehead is ~12 cm
      in front of and ~10 cm above the head joint). rig_pitch_deg: per-subject range of the
      optical axis's tilt below the head's forward direction (90 = straight down); 70-100
      puts the torso in the upper half of the image circle and the feet near its centre.
      rig_roll_deg: 180 turns the image so the wearer is at its top. rig_jitter_*: std of
      per-subject mounting differences.
    neck_flexion_deg: per-sequence range of the head's forward bow (positive looks down).
    rot_noise_deg: std (degrees) of each axis-angle component of the per-joint weak-label
      rotation noise, so the RMS per-joint error is sqrt(3) times this.
    betas_noise: std of the additive weak-label shape noise.
    outlier_fraction / outlier_rot_deg: that fraction of frames gets, on every joint, an
      extra rotation about a random axis by an angle uniform in [0.5, 1] * outlier_rot_deg.
    seq_len / fps: frames per motion sequence and their time step.
    """

    section: ClassVar[str] = "synth"

    seed: int = 0
    subjects_train: PositiveInt = 8
    subjects_val: NonNegativeInt = 1
    subjects_test: PositiveInt = 2
    frames_train: NonNegativeInt = 2000
    frames_val: NonNegativeInt = 200
    frames_test: NonNegativeInt = 400
    frame_size: Annotated[int, Range(16)] = 256
    camera: dict | None = None
    seq_len: PositiveInt = 20
    fps: PositiveFloat = 8.0
    rot_noise_deg: NonNegativeFloat = 6.0
    betas_noise: NonNegativeFloat = 0.3
    outlier_fraction: UnitInterval = 0.08
    outlier_rot_deg: NonNegativeFloat = 40.0
    rig_offset_m: tuple[float, float, float] = (0.0, 0.11, 0.20)
    rig_pitch_deg: tuple[float, float] = (70.0, 100.0)
    rig_roll_deg: float = 180.0
    rig_jitter_m: NonNegativeFloat = 0.01
    rig_jitter_deg: NonNegativeFloat = 3.0
    neck_flexion_deg: tuple[float, float] = (0.0, 25.0)
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)

    def __post_init__(self):
        super().__post_init__()
        if self.frames_val > 0 and self.subjects_val < 1:
            raise ValueError("synth.subjects_val must be at least 1 when frames_val > 0")

    def subjects(self, split: str) -> tuple[int, ...]:
        """Subject ids of a split: train first, then val, then test (disjoint ranges)."""
        a, b = self.subjects_train, self.subjects_train + self.subjects_val
        ranges = {"train": range(0, a), "val": range(a, b), "test": range(b, b + self.subjects_test)}
        return tuple(ranges[split])

    def frames(self, split: str) -> int:
        return {"train": self.frames_train, "val": self.frames_val, "test": self.frames_test}[split]


@dataclasses.dataclass(frozen=True)
class BodyConfig(_Section):
    """Which body model turns pose + shape into a mesh.

    smpl_path: a user-supplied SMPL model file (.pkl official layout, or .npz from
        `smpl.save_npz`) or a folder of them; None uses the embedded, licence-free
        procedural body.
    num_betas: shape coefficients used (10 in the paper).
    gender: which model of a folder to use; a single file decides the body itself.
    """

    section: ClassVar[str] = "body"

    smpl_path: str | None = None
    num_betas: Annotated[int, Range(1, 300)] = 10
    gender: Gender = "neutral"


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole configuration of a run: one section per concern."""

    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    synth: SynthConfig = dataclasses.field(default_factory=SynthConfig)
    body: BodyConfig = dataclasses.field(default_factory=BodyConfig)
