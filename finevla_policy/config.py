"""Policy and trainer configuration, and the presets ``smoke``, ``cpu`` (default), ``paper``.

Each config validates itself and names both values when two disagree.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

from finevla_policy.text import TEXT_DIM


@dataclass
class PolicyConfig:
    """Model sizes and chunking. ``head`` selects the action head from the registry;
    ``head_options`` are that head's own settings (see heads/<name>/configuration_<name>.py).
    """

    head: str = "oft"
    d_model: int = 128
    n_layers: int = 2
    n_heads: int = 4
    ff_mult: int = 4
    dropout: float = 0.0
    chunk_len: int = 16
    exec_horizon: int = 8
    max_text_tokens: int = 128
    text_slots: int = 8  # instruction tokens in the trunk (resampled); 0 = every token
    lang_dropout: float = 0.1
    head_options: dict[str, Any] = field(default_factory=dict)
    # the camera path (off by default): camera feature keys of the dataset, frame size,
    # encoder (none | efficientnet_lite0 | small_cnn), image tokens per camera = grid^2
    cameras: list[str] = field(default_factory=list)
    image_size: int = 96
    image_encoder: str = "none"
    image_grid: int = 2
    # filled from the training data
    state_dim: int = 0
    action_dim: int = 0
    state_layout: dict[str, list[int]] = field(default_factory=dict)
    text_dim: int = TEXT_DIM

    def __post_init__(self) -> None:
        if self.exec_horizon > self.chunk_len:
            raise ValueError(f"exec_horizon ({self.exec_horizon}) > chunk_len ({self.chunk_len})")
        if self.chunk_len < 1 or self.exec_horizon < 1:
            raise ValueError(f"chunk_len ({self.chunk_len}) and exec_horizon "
                             f"({self.exec_horizon}) must be >= 1")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model ({self.d_model}) is not a multiple of n_heads "
                             f"({self.n_heads})")
        if self.text_slots < 0:
            raise ValueError(f"text_slots ({self.text_slots}) must be >= 0")
        if not 0.0 <= self.lang_dropout < 1.0:
            raise ValueError(f"lang_dropout ({self.lang_dropout}) must be in [0, 1)")
        self._check_camera()
        from finevla_policy.heads import head_names

        if self.head not in head_names():
            raise ValueError(f"unknown head {self.head!r}; registered heads: {head_names()}")

    def _check_camera(self) -> None:
        from finevla_policy.vision import ENCODERS

        if self.image_encoder not in ENCODERS:
            raise ValueError(f"unknown image_encoder {self.image_encoder!r}; one of {ENCODERS}")
        if bool(self.cameras) != (self.image_encoder != "none"):
            raise ValueError(f"cameras {self.cameras} and image_encoder "
                             f"{self.image_encoder!r} disagree: name cameras with an encoder "
                             "other than 'none', or neither")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras {self.cameras}: a camera is named twice")
        if not 32 <= self.image_size <= 256:
            raise ValueError(f"image_size ({self.image_size}) must be in [32, 256]")
        if not 1 <= self.image_grid <= 8:
            raise ValueError(f"image_grid ({self.image_grid}) must be in [1, 8]")

    @property
    def camera(self) -> dict[str, Any] | None:
        """The checkpoint's ``observation.camera`` record (None: state only)."""
        if not self.cameras:
            return None
        from finevla_policy.vision import efficientnet_id

        return {"names": list(self.cameras), "size": self.image_size,
                "encoder": self.image_encoder, "grid": self.image_grid,
                "weights": efficientnet_id() if self.image_encoder == "efficientnet_lite0"
                else None}

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PolicyConfig:
        return cls(**_known(cls, d, "policy config"))


@dataclass
class TrainConfig:
    steps: int = 3000
    batch_size: int = 64
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    seed: int = 0
    val_fraction: float = 0.1
    val_every: int = 250
    val_batches: int = 4
    checkpoint_every: int = 1000
    device: str = "cpu"  # cpu, cuda, cuda:N, or auto (cuda when torch sees one, else cpu)
    threads: int | None = None

    def __post_init__(self) -> None:
        check_device_name(self.device, "train config: device")
        if self.warmup_steps > self.steps:
            raise ValueError(f"warmup_steps ({self.warmup_steps}) > steps ({self.steps})")
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError(f"steps ({self.steps}) and batch_size ({self.batch_size}) "
                             "must be >= 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction ({self.val_fraction}) must be in [0, 1)")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        return cls(**_known(cls, d, "train config"))


_DEVICE = re.compile(r"cpu|auto|cuda(:\d+)?")


def check_device_name(name: str, what: str = "device") -> None:
    """A device string this package accepts (validated before torch sees it)."""
    if not isinstance(name, str) or not _DEVICE.fullmatch(name):
        raise ValueError(f"{what} {name!r}: expected cpu, cuda, cuda:N or auto")


def resolve_device(name: str, what: str = "device") -> str:
    """``name`` as a torch device string: ``auto`` becomes cuda where torch sees a GPU and cpu
    elsewhere; cuda on a machine without one is a clear error, not a torch traceback."""
    import torch

    check_device_name(name, what)
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"{what} {name!r}: torch {torch.__version__} sees no CUDA GPU on "
                             "this machine (use cpu, or auto to fall back to it)")
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise ValueError(f"{what} {name!r}: this machine has "
                             f"{torch.cuda.device_count()} CUDA device(s)")
    return name


def _known(cls, d: dict[str, Any], what: str) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{what}: unknown field(s) {unknown}; known: {sorted(names)}")
    return dict(d)


PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "smoke": {
        "policy": {"d_model": 32, "n_layers": 1, "n_heads": 2, "chunk_len": 4,
                   "exec_horizon": 2, "max_text_tokens": 32, "text_slots": 4,
                   "cameras": [], "image_size": 64, "image_encoder": "none"},
        "train": {"steps": 30, "batch_size": 16, "warmup_steps": 3, "val_every": 10,
                  "val_batches": 1, "checkpoint_every": 30},
    },
    "cpu": {
        "policy": {"d_model": 128, "n_layers": 2, "n_heads": 4, "chunk_len": 16,
                   "exec_horizon": 8, "max_text_tokens": 256,
                   "cameras": [], "image_size": 96, "image_encoder": "none"},
        "train": {"steps": 3000, "batch_size": 64},
    },
    "paper": {
        "policy": {"d_model": 512, "n_layers": 8, "n_heads": 8, "chunk_len": 50,
                   "exec_horizon": 25, "max_text_tokens": 192, "text_slots": 16,
                   "dropout": 0.1, "cameras": [], "image_size": 128,
                   "image_encoder": "none"},
        "train": {"steps": 60000, "batch_size": 128, "lr": 1e-4, "warmup_steps": 1000,
                  "val_every": 1000, "checkpoint_every": 5000, "device": "auto"},
    },
}


def preset(name: str, head: str = "oft", policy: dict | None = None,
           train: dict | None = None) -> tuple[PolicyConfig, TrainConfig]:
    """The preset's configs with ``policy`` / ``train`` overrides applied."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {sorted(PRESETS)}")
    p = {**PRESETS[name]["policy"], "head": head, **(policy or {})}
    t = {**PRESETS[name]["train"], **(train or {})}
    return PolicyConfig.from_dict(p), TrainConfig.from_dict(t)
