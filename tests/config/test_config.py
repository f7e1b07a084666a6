"""Config loading: the shipped file and presets validate; bad files name file, source, field."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from finevla_pipeline.config import (
    ACTION_TAGS,
    PRESETS_DIR,
    STATE_TAGS,
    ConfigError,
    load_config,
    load_preset,
)

REPO = Path(__file__).resolve().parents[2]


def _write(tmp_path: Path, doc: dict) -> Path:
    p = tmp_path / "finevla.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def _g1_source(**over) -> dict:
    src = {"name": "g1", "format": "lerobot", "path": "/nonexistent", "preset": "g1_inspire_26"}
    src.update(over)
    return src


def test_tag_counts_match_spec():
    assert len(STATE_TAGS) == 5 and len(ACTION_TAGS) == 15


def test_shipped_config_loads():
    cfg = load_config(REPO / "finevla.yaml")
    names = [s.name for s in cfg.sources]
    assert "g1" in names and cfg.root.is_absolute()


@pytest.mark.parametrize("preset", sorted(p.stem for p in PRESETS_DIR.glob("*.yaml")))
def test_every_preset_validates(preset):
    fm = load_preset(preset)
    assert fm.slices


def test_unknown_tag_names_file_source_and_field(tmp_path):
    fm = {"slices": [{"name": "arm", "kind": "joint",
                      "state": {"start": 0, "stop": 7, "tag": "abs_joint"},
                      "action": {"start": 0, "stop": 7, "tag": "abs_bogus"}}]}
    p = _write(tmp_path, {"sources": [_g1_source(preset=None, field_map=fm)]})
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    msg = str(ei.value)
    assert str(p) in msg and "source 'g1'" in msg and "action" in msg and "abs_bogus" in msg


def test_eef_width_checked(tmp_path):
    fm = {"slices": [{"name": "eef", "kind": "eef",
                      "state": {"start": 0, "stop": 6, "tag": "abs_quat"}}]}
    p = _write(tmp_path, {"sources": [_g1_source(preset=None, field_map=fm)]})
    with pytest.raises(ConfigError, match=r"needs 7 values"):
        load_config(p)


def test_unknown_preset(tmp_path):
    p = _write(tmp_path, {"sources": [_g1_source(preset="nope")]})
    with pytest.raises(ConfigError, match=r"source 'g1'.*unknown preset 'nope'"):
        load_config(p)


def test_duplicate_sources_and_missing_path(tmp_path):
    p = _write(tmp_path, {"sources": [_g1_source(), _g1_source()]})
    with pytest.raises(ConfigError, match="repeated"):
        load_config(p)
    p = _write(tmp_path, {"sources": [_g1_source(path=None)]})
    with pytest.raises(ConfigError, match=r"source 'g1'.*path"):
        load_config(p)


def test_extra_field_rejected(tmp_path):
    p = _write(tmp_path, {"sources": [_g1_source(thresholds={"min_secs": 2})]})
    with pytest.raises(ConfigError, match=r"source 'g1': thresholds.min_secs"):
        load_config(p)


def test_relative_paths_resolve_against_config_file(tmp_path):
    p = _write(tmp_path, {"data_root": "out", "sources": [_g1_source(path="ds")]})
    cfg = load_config(p)
    assert cfg.root == (tmp_path / "out").resolve()
    assert cfg.source_path(cfg.source("g1")) == (tmp_path / "ds").resolve()


def test_no_sources_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match=r"finevla.yaml: sources: at least one source"):
        load_config(_write(tmp_path, {"data_root": "d", "sources": []}))


def test_preset_is_a_name_not_a_path(tmp_path):
    evil = tmp_path / "evil.yaml"
    evil.write_text("slices: []\n")
    rel = "../" * 12 + str(evil.with_suffix("")).lstrip("/")
    with pytest.raises(ConfigError, match=r"source 'g1': preset: unknown preset"):
        load_config(_write(tmp_path, {"sources": [_g1_source(preset=rel)]}))


def test_broken_config_fails_when_the_code_location_loads(tmp_path):
    import os
    import subprocess
    import sys

    bad = _write(tmp_path, {"sources": [_g1_source(preset="nope")]})
    res = subprocess.run([sys.executable, "-c", "from finevla_pipeline.definitions import defs"],
                         env={**os.environ, "FINEVLA_CONFIG": str(bad)},
                         capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode != 0
    assert f"{bad}: source 'g1': preset: unknown preset 'nope'" in res.stderr


def test_trainer_seeds(tmp_path):
    src = {"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef"}
    cfg = load_config(_write(tmp_path, {"sources": [src], "train": {"seed": 4}}))
    assert cfg.train.trainer_seeds == [4]  # no seeds: train.seed alone, the one-seed layout
    cfg = load_config(_write(tmp_path, {"sources": [src], "train": {"seeds": [2, 0, 1]}}))
    assert cfg.train.trainer_seeds == [2, 0, 1]  # the first is the primary
    for bad, why in (([0, 1, 0], "seeds must be unique"), ([-1], "seeds must be >= 0")):
        with pytest.raises(ConfigError, match=rf"finevla.yaml: train.seeds: {why}"):
            load_config(_write(tmp_path, {"sources": [src], "train": {"seeds": bad}}))
