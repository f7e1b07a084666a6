"""The consumers of the sim ground truth read it through its one typed reader
(``finevla_policy.sim.recording.load_ground_truth``), on six real rows of a generated
dataset's ``ground_truth.parquet`` (tests/bench/data/sim_ground_truth.jsonl), written by the
sim's own writer."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
import yaml

from finevla_policy.sim.recording import write_ground_truth

ROWS = Path(__file__).resolve().parents[1] / "bench" / "data" / "sim_ground_truth.jsonl"


@pytest.fixture
def rows() -> list[dict]:
    return [json.loads(line) for line in ROWS.read_text().splitlines()]


@pytest.fixture
def dataset(tmp_path: Path, rows: list[dict]) -> Path:
    write_ground_truth(rows, tmp_path / "dataset")
    return tmp_path / "dataset"


def test_annotate_reads_targets_and_landmarks(dataset: Path, rows: list[dict]) -> None:
    from finevla_pipeline.annotate.pipeline import privileged_landmarks, privileged_objects

    objects = privileged_objects(dataset, "sim")
    assert objects == {
        f"sim/{r['episode_index']}":
            {"target": json.loads(r["detected"])["lifted_object"].replace("_", " ")}
        for r in rows}
    marks = privileged_landmarks(dataset, "sim", objects)
    for r in rows:
        eid, scene = f"sim/{r['episode_index']}", json.loads(r["scene"])["objects"]
        others = {k.replace("_", " "): v[:3] for k, v in scene.items()
                  if k.replace("_", " ") != objects[eid]["target"]}
        assert marks.get(eid, {}) == others, eid
    assert marks["sim/0"] == {"blue cube": pytest.approx(
        json.loads(rows[0]["scene"])["objects"]["blue_cube"][:3])}


def test_a_bad_scene_names_the_file_the_episode_and_the_column(dataset: Path,
                                                               rows: list[dict]) -> None:
    from finevla_pipeline.annotate.pipeline import privileged_landmarks

    write_ground_truth([{**rows[0], "scene": "[1, 2]"}, *rows[1:]], dataset)
    with pytest.raises(ValueError, match=r"ground_truth.parquet: episode 0: column 'scene' "
                                         r"is not a JSON object"):
        privileged_landmarks(dataset, "sim", {})


def _sim_source(tmp_path: Path):
    from finevla_pipeline.config import load_config

    path = tmp_path / "finevla.yaml"
    path.write_text(yaml.safe_dump({
        "data_root": str(tmp_path / "data"),
        "sources": [{"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef"}]}))
    return load_config(path).source("sim")


def test_the_mixture_pool_reads_task_and_variant(tmp_path: Path, dataset: Path,
                                                  rows: list[dict]) -> None:
    from finevla_pipeline.mixtures.pool import _ground_truth

    index = pl.DataFrame({"episode_index": [r["episode_index"] for r in rows],
                          "dataset_dir": [str(dataset)] * len(rows)})
    got = _ground_truth(index, _sim_source(tmp_path))
    assert got == {r["episode_index"]: (r["task"], r["task_name"], r["variant"]) for r in rows}
    # a table without the variants cannot say what to hold out: an error naming the file
    write_ground_truth([{k: v for k, v in r.items() if k != "variant"} for r in rows], dataset)
    with pytest.raises(ValueError, match=r"ground_truth.parquet: episode 0: no variant"):
        _ground_truth(index, _sim_source(tmp_path))
