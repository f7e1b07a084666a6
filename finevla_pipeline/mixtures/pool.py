"""The episode pool of a mixture: every raw episode of the training sources, with its raw
instruction, its FG instruction (if verified) and why it is excluded, if it is.

Inputs per source (read from disk, a missing one names the asset to materialize):
``raw/<source>/index.parquet`` (raw_episodes), ``canonical/<source>/episodes.parquet``
(canonical_episodes: only ``kept`` episodes are trained on), ``verified/<source>.parquet``
(verified_annotations; ``provenance`` tells representatives, ``verified``, from
``propagated`` members) and, for generated sim sources, the dataset's
``ground_truth.parquet`` (the variant and task name of each episode, for the held-out set;
read by ``finevla_policy.sim.recording.load_ground_truth``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import polars as pl

from finevla_pipeline.config import Config, SourceConfig, TrainSpec
from finevla_pipeline.mixtures.text import fg_text
from finevla_pipeline.storage import DataRoot

POOL_SCHEMA: dict[str, pl.DataType] = {
    "episode_id": pl.String(), "source": pl.String(), "episode_index": pl.Int64(),
    "length": pl.Int64(), "task": pl.String(), "variant": pl.String(),
    "raw_instruction": pl.String(), "fg_instruction": pl.String(),
    "fg_provenance": pl.String(), "excluded": pl.String(),
}


class MissingInputError(FileNotFoundError):
    """An upstream table is missing; the message names the source and the asset."""


def require(path: Path, source: str, asset: str) -> Path:
    if not path.is_file():
        raise MissingInputError(f"{path}: not found; materialize {asset} for source partition "
                                f"{source!r} first")
    return path


def in_bench_split(episode_id: str, fraction: float, salt: str) -> bool:
    """Stable hash membership: sha256(salt|id) as a number in [0, 1) below ``fraction``."""
    if fraction <= 0:
        return False
    h = hashlib.sha256(f"{salt}|{episode_id}".encode()).digest()
    return int.from_bytes(h[:8], "big") / 2.0**64 < fraction


def _ground_truth(index: pl.DataFrame, src: SourceConfig) -> dict[int, tuple[str, str, str]]:
    """episode_index -> (env id, task name, variant) from a sim dataset's ground truth (read
    by :func:`finevla_policy.sim.recording.load_ground_truth`, the one reader).

    A generated (maniskill) source must have one: without it the held-out variants could
    not be told apart, so its absence is an error, never a silent pass."""
    from finevla_policy.sim.recording import ground_truth_path, load_ground_truth

    dirs = sorted(set(index["dataset_dir"].drop_nulls().to_list())) if index.height else []
    out: dict[int, tuple[str, str, str]] = {}
    for d in dirs:
        path = ground_truth_path(Path(d))
        if not path.is_file():
            if src.format == "maniskill":
                raise MissingInputError(f"{path}: not found; source {src.name!r} is generated "
                                        "(maniskill) and its ground truth names the variants "
                                        "to hold out; materialize raw_episodes again")
            continue
        for idx, t in load_ground_truth(Path(d)).items():
            missing = [k for k in ("task", "task_name", "variant") if getattr(t, k) is None]
            if missing:
                raise ValueError(f"{path}: episode {idx}: no {', '.join(missing)} (the "
                                 "held-out set needs the task and the variant of each episode)")
            out[idx] = (str(t.task), str(t.task_name), str(t.variant))
    return out


def _fg_table(root: DataRoot, source: str, required: bool) -> dict[str, tuple[str, str]]:
    """episode_id -> (FG instruction, provenance) from verified/<source>.parquet."""
    path = root.verified(source)
    if not path.is_file():
        if required:
            require(path, source, "verified_annotations")
        return {}
    df = pl.read_parquet(path, columns=["episode_id", "steps_json", "provenance"])
    out = {}
    for eid, steps, prov in df.iter_rows():
        try:
            text = fg_text(json.loads(steps))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: episode {eid}: field steps_json is not a JSON object "
                             f"of steps: {err}") from None
        if text:
            out[str(eid)] = (text, str(prov))
    return out


def _exclusion(row: dict, kept: dict[str, tuple[bool, str]], train: TrainSpec,
               gt: tuple[str, str, str] | None) -> str | None:
    """Why an episode is in no mixture (None: it is usable)."""
    eid, held = row["episode_id"], train.held_out
    ok, reason = kept.get(eid, (False, "not in canonical/episodes.parquet"))
    if not ok:
        return f"quality gate: {reason}"
    names = {row["task"], *(gt[:2] if gt else ())}
    if gt and gt[2] in held.variants:
        return f"held out: variant {gt[2]}"
    hit = sorted(names & set(held.tasks))
    if hit:
        return f"held out: task {hit[0]}"
    if eid in held.episodes:
        return "held out: episode"
    if is_bench(eid, train):
        return "bench split"
    return None


def source_pool(root: DataRoot, src: SourceConfig, train: TrainSpec, need_fg: bool
                ) -> pl.DataFrame:
    """The pool rows of one source (schema :data:`POOL_SCHEMA`)."""
    index = pl.read_parquet(require(root.raw_index(src.name), src.name, "raw_episodes"))
    eps = pl.read_parquet(require(root.canonical_episodes(src.name), src.name,
                                  "canonical_episodes"), columns=["episode_id", "kept", "reason"])
    kept = {r[0]: (bool(r[1]), str(r[2] or "rejected")) for r in eps.iter_rows()}
    fg = _fg_table(root, src.name, need_fg)
    gt = _ground_truth(index, src)
    rows = []
    for r in index.iter_rows(named=True):
        g = gt.get(int(r["episode_index"]))
        text, prov = fg.get(r["episode_id"], (None, None))
        rows.append({"episode_id": r["episode_id"], "source": src.name,
                     "episode_index": int(r["episode_index"]), "length": int(r["length"]),
                     "task": r["task"], "variant": g[2] if g else None,
                     "raw_instruction": r["task"], "fg_instruction": text,
                     "fg_provenance": prov,
                     "excluded": _exclusion(r, kept, train, g)})
    return pl.DataFrame(rows, schema=POOL_SCHEMA)


def episode_pool(cfg: Config, need_fg: bool = True) -> pl.DataFrame:
    """The pool over ``cfg.train_sources()``, sorted by source then episode index."""
    root = DataRoot(cfg.root)
    parts = [source_pool(root, s, cfg.train, need_fg) for s in cfg.train_sources()]
    return pl.concat(parts).sort("source", "episode_index")


def is_bench(episode_id: str, train: TrainSpec) -> bool:
    """Whether an episode is in the benchmark split (``train.bench_split``)."""
    spec = train.bench_split
    return episode_id in spec.episodes or in_bench_split(episode_id, spec.fraction, spec.salt)


def bench_split(cfg: Config, sources: list[str] | None = None) -> list[str]:
    """Episode ids of the benchmark split, from the raw index of ``sources`` (default: every
    configured source). No mixture ever contains one of them."""
    root = DataRoot(cfg.root)
    out = []
    for name in sources or [s.name for s in cfg.sources]:
        index = pl.read_parquet(require(root.raw_index(name), name, "raw_episodes"),
                                columns=["episode_id"])
        out += [e for e in index["episode_id"] if is_bench(e, cfg.train)]
    return out
