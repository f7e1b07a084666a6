"""Training input of the steerable policy.

The pipeline side (``finevla_pipeline.train_data.build_training_set``) builds a
:class:`TrainingSet` from a mixture manifest; this package never imports the pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class EpisodeArrays:
    """One episode's arrays.

    state:  Float[np.ndarray, "T Ds"] canonical proprio state (+ object state), float32
    action: Float[np.ndarray, "T Da"] canonical absolute action targets, float32
    images: camera key -> UInt8[np.ndarray, "T 3 S S"] frames (optional; the camera path)
    """

    episode_id: str
    state: np.ndarray
    action: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("state", "action"):
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.ndim != 2:
                raise ValueError(
                    f"episode {self.episode_id}: field {name} must be a 2-D array [T, D], "
                    f"got {getattr(arr, 'shape', type(arr).__name__)}"
                )
            if not np.isfinite(arr).all():
                raise ValueError(f"episode {self.episode_id}: field {name} has NaN/inf values")
        if self.state.shape[0] != self.action.shape[0]:
            raise ValueError(
                f"episode {self.episode_id}: state has {self.state.shape[0]} frames but "
                f"action has {self.action.shape[0]}"
            )
        if self.state.shape[0] < 1:
            raise ValueError(f"episode {self.episode_id}: no frames")
        for cam, img in self.images.items():
            if (not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 4
                    or img.shape[1] != 3 or img.shape[2] != img.shape[3]):
                raise ValueError(f"episode {self.episode_id}: images[{cam!r}] must be uint8 "
                                 f"[T, 3, S, S], got {getattr(img, 'dtype', None)} "
                                 f"{getattr(img, 'shape', type(img).__name__)}")
            if img.shape[0] != self.state.shape[0]:
                raise ValueError(f"episode {self.episode_id}: images[{cam!r}] has "
                                 f"{img.shape[0]} frames but state has {self.state.shape[0]}")


@dataclass(frozen=True)
class ManifestRow:
    """One candidate draw: an episode (by position in ``TrainingSet.episodes``), its
    instruction, the instruction kind ("fg" | "raw") and the draw weight."""

    episode: int
    instruction: str
    weight: float
    kind: str = "raw"


@dataclass(frozen=True)
class TrainingSet:
    """Per-episode arrays plus the mixture rows that say which (episode, instruction) pairs
    to draw and how often. Weights of ``rows`` are renormalised to sum to 1 by the sampler.

    ``state_layout`` names the slices of the state vector (e.g. ``{"proprio": [0, 8],
    "object": [8, 15]}``), stored in the checkpoint config as the observation layout.
    """

    episodes: list[EpisodeArrays]
    rows: list[ManifestRow]
    state_layout: dict[str, list[int]] = field(default_factory=dict)
    action_names: list[str] = field(default_factory=list)
    source: str = ""

    def __post_init__(self) -> None:
        if not self.episodes:
            raise ValueError("TrainingSet: no episodes")
        if not self.rows:
            raise ValueError("TrainingSet: no manifest rows")
        ds = {e.state.shape[1] for e in self.episodes}
        da = {e.action.shape[1] for e in self.episodes}
        if len(ds) != 1 or len(da) != 1:
            raise ValueError(f"TrainingSet: episodes disagree on dims: state {ds}, action {da}")
        cams = {e.episode_id: tuple(sorted((k, v.shape[2]) for k, v in e.images.items()))
                for e in self.episodes}
        if len(set(cams.values())) > 1:
            first = self.episodes[0].episode_id
            other = next(k for k, v in cams.items() if v != cams[first])
            raise ValueError(f"TrainingSet: episodes disagree on cameras/sizes: {first} has "
                             f"{cams[first]}, {other} has {cams[other]}")
        n = len(self.episodes)
        for r in self.rows:
            if not 0 <= r.episode < n:
                raise ValueError(f"TrainingSet: manifest row points at episode {r.episode} of {n}")
            if not (r.weight >= 0 and np.isfinite(r.weight)):
                raise ValueError(f"TrainingSet: row for episode {r.episode} has weight {r.weight}")
        if sum(r.weight for r in self.rows) <= 0:
            raise ValueError("TrainingSet: manifest weights sum to 0")

    @property
    def state_dim(self) -> int:
        return int(self.episodes[0].state.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.episodes[0].action.shape[1])

    @property
    def cameras(self) -> dict[str, int]:
        """Camera key -> frame size of the episodes' images (empty: state only)."""
        return {k: int(v.shape[2]) for k, v in self.episodes[0].images.items()}

    @property
    def episode_ids(self) -> list[str]:
        return [e.episode_id for e in self.episodes]

    @property
    def instructions(self) -> list[str]:
        """Unique instructions in first-appearance order."""
        return list(dict.fromkeys(r.instruction for r in self.rows))
