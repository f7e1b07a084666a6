"""Data-root layout, atomic writes and content hashes.

Every asset writes through these helpers: a temporary sibling is written first and then
renamed over the target, so a killed run leaves the previous materialization intact and
never a half-written file. The temporary sibling a killed writer leaves behind is swept by
the next write of the same target (:func:`sweep_stale_siblings`). The writers live in
``finevla_policy.storage`` (the policy package writes checkpoints and sim datasets with the
same guarantees and may not import this package); this module re-exports them next to the
data-root layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from finevla_policy.storage import (  # noqa: F401  (re-exported)
    STALE_AFTER_S,
    atomic_dir,
    atomic_path,
    content_hash,
    episode_id,
    file_hash,
    pid_alive,
    sweep_stale_siblings,
    write_bytes,
    write_json,
    write_parquet,
)


@dataclass(frozen=True)
class DataRoot:
    """Layout of everything the DAG writes (see DESIGN.md, "The DAG")."""

    root: Path

    def raw_dir(self, source: str) -> Path:
        return self.root / "raw" / source

    def raw_dataset_dir(self, source: str) -> Path:
        """The LeRobot v3.0 dataset for a source (converted or generated if needed)."""
        return self.raw_dir(source) / "dataset"

    def raw_index(self, source: str) -> Path:
        return self.raw_dir(source) / "index.parquet"

    def canonical_dir(self, source: str) -> Path:
        return self.root / "canonical" / source

    def canonical_frames(self, source: str) -> Path:
        return self.canonical_dir(source) / "frames.parquet"

    def canonical_episodes(self, source: str) -> Path:
        return self.canonical_dir(source) / "episodes.parquet"

    def dtw_dir(self, source: str) -> Path:
        return self.root / "dtw" / source

    def clusters(self, source: str) -> Path:
        return self.root / "clusters" / f"{source}.parquet"

    def reps(self, source: str) -> Path:
        return self.root / "reps" / f"{source}.parquet"

    def drafts(self, source: str) -> Path:
        return self.root / "drafts" / f"{source}.parquet"

    def verified(self, source: str) -> Path:
        return self.root / "verified" / f"{source}.parquet"

    def plots_dir(self, source: str) -> Path:
        return self.root / "plots" / source

    def cache_dir(self, name: str) -> Path:
        return self.root / "cache" / name

    @property
    def dagster_home(self) -> Path:
        return self.root / "dagster_home"

    @property
    def review_db(self) -> Path:
        return self.root / "review" / "review.sqlite"
