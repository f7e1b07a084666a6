"""``finevla config check`` checks sources against their files: missing paths, slices wider
than the dataset's vectors, keys the dataset lacks, and a bad source beside good ones."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from finevla_pipeline.cli.config import main
from finevla_pipeline.sources.synthetic import SyntheticSpec, default_field_map, write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("cc") / "ds",
                         SyntheticSpec(n_episodes=1, length=10))


def _cfg(tmp_path: Path, sources: list[dict]) -> str:
    p = tmp_path / "finevla.yaml"
    p.write_text(yaml.safe_dump({"data_root": str(tmp_path / "data"), "sources": sources}))
    return str(p)


def _src(name: str, path: Path, fm: dict | None = None, **kw) -> dict:
    return {"name": name, "format": "lerobot", "path": str(path),
            "field_map": fm or default_field_map().model_dump(mode="json"), **kw}


def test_good_source_passes(tmp_path: Path, dataset: Path, capsys) -> None:
    assert main(["check", "--config", _cfg(tmp_path, [_src("g1", dataset)])]) == 0
    assert capsys.readouterr().out.strip().endswith("ok")


def test_slice_wider_than_the_vectors_and_unknown_key(tmp_path: Path, dataset: Path,
                                                      capsys) -> None:
    fm = default_field_map().model_dump(mode="json")
    fm["slices"].append({"name": "extra", "kind": "joint",
                         "state": {"start": 14, "stop": 16, "tag": "abs_joint"}})
    fm["slices"].append({"name": "head", "kind": "joint",
                         "state": {"key": "observation.head", "start": 0, "stop": 3,
                                   "tag": "abs_joint"}})
    cfg = _cfg(tmp_path, [_src("g1", dataset, fm)])
    assert main(["check", "--config", cfg]) == 1
    out = capsys.readouterr().out
    info = dataset / "meta" / "info.json"
    assert (f"{cfg}: source 'g1': field_map.slices[3] ('extra').state: [14:16] is wider than "
            f"'observation.state', which has 14 values in {info}") in out
    assert "slices[4] ('head').state: key 'observation.head' is not a feature" in out


def test_missing_path_and_bad_preset_beside_a_good_source(tmp_path: Path, dataset: Path,
                                                          capsys) -> None:
    cfg = _cfg(tmp_path, [_src("good", dataset), _src("gone", tmp_path / "nope"),
                          {"name": "typo", "format": "lerobot", "path": str(dataset),
                           "preset": "g1_inspire_2"}])
    assert main(["check", "--config", cfg]) == 1
    out = capsys.readouterr().out
    assert f"{cfg}: source 'gone': path: {tmp_path / 'nope'} does not exist" in out
    assert f"{cfg}: source 'typo': preset: unknown preset 'g1_inspire_2'" in out
    assert "good" in out and "1 problem" in out
