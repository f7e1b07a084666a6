"""Shared pieces of the bench tests.

``data/sim_ground_truth.jsonl`` holds six real rows of a generated sim dataset's
``ground_truth.parquet`` (FineVLA-Color/Approach/Rotate/Stack/Pose, seed 0, one row each
plus a Stack row with a missed grasp and its retry), written by
``finevla_policy.sim.recording`` and copied as JSON lines so the unit tests need no
simulator. They are read with the real typed reader (``recording.episode_truth``).
"""

from __future__ import annotations

import json
from pathlib import Path

from finevla_pipeline.bench.answerers import BenchEpisode
from finevla_pipeline.bench.facts import EpisodeFacts, facts_from_truth
from finevla_pipeline.bench.items import caption_items, vqa_items
from finevla_policy.sim.recording import episode_truth

DATA = Path(__file__).resolve().parent / "data"


def sim_rows() -> list[dict]:
    return [json.loads(line) for line in (DATA / "sim_ground_truth.jsonl").read_text().splitlines()]


def sim_facts() -> list[EpisodeFacts]:
    out = []
    for row in sim_rows():
        t = episode_truth(row)
        out.append(facts_from_truth(t, f"sim/{t.episode_index}", "sim", row["raw_instruction"]))
    return out


def sim_episodes(seed: int = 0) -> list[BenchEpisode]:
    eps = []
    for ep in sim_facts():
        qs = vqa_items(ep, seed, ep.target)
        caps = caption_items(ep, [f.text for f in ep.facts if f.slot == "primitive"])
        idx = int(ep.episode_id.rsplit("/", 1)[1])
        eps.append(BenchEpisode(ep.episode_id, idx, "sim", ep.task, "", 0, tuple(qs), tuple(caps)))
    return eps
