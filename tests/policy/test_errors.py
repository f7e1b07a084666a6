"""Bad input fails with an error that names what is wrong."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from policy_helpers import smooth_set

from finevla_policy import load_policy
from finevla_policy.checkpoint import CheckpointError
from finevla_policy.config import PolicyConfig, TrainConfig, preset
from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet
from finevla_policy.heads import head_config
from finevla_policy.train import train_policy


def test_unknown_head_and_preset():
    with pytest.raises(ValueError, match=r"unknown head 'diffusion'; registered heads: "
                                         r"\['flow', 'oft'\]"):
        PolicyConfig(head="diffusion")
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        preset("huge")
    with pytest.raises(ValueError, match=r"exec_horizon \(20\) > chunk_len \(16\)"):
        PolicyConfig(exec_horizon=20)
    with pytest.raises(ValueError, match=r"warmup_steps \(50\) > steps \(10\)"):
        TrainConfig(steps=10, warmup_steps=50)
    with pytest.raises(ValueError, match=r"flow head: unknown option\(s\) \['steps'\]"):
        head_config("flow", {"steps": 3})


def test_training_set_names_the_episode():
    good = EpisodeArrays("toy/0", np.zeros((3, 2), np.float32), np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="episode toy/1: state has 3 frames but action has 2"):
        EpisodeArrays("toy/1", np.zeros((3, 2), np.float32), np.zeros((2, 1), np.float32))
    with pytest.raises(ValueError, match="episode toy/2: field action has NaN"):
        EpisodeArrays("toy/2", np.zeros((2, 2), np.float32), np.full((2, 1), np.nan, np.float32))
    with pytest.raises(ValueError, match="manifest row points at episode 4 of 1"):
        TrainingSet([good], [ManifestRow(4, "x", 1.0)])


@pytest.fixture
def checkpoint(tmp_path, text_cache_dir):
    p, t = preset("smoke", "oft", train={"steps": 3, "warmup_steps": 1})
    train_policy(smooth_set(), tmp_path / "ck", p, t, text_cache_dir, progress=False)
    return tmp_path / "ck"


def test_corrupt_checkpoint(checkpoint):
    weights = checkpoint / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(CheckpointError, match=r"model.safetensors is not a readable "
                                              r"safetensors file"):
        load_policy(checkpoint)


def test_checkpoint_config_errors(checkpoint, tmp_path):
    cfg = checkpoint / "config.json"
    data = json.loads(cfg.read_text())
    cfg.write_text(json.dumps({**data, "format": "other/9"}))
    with pytest.raises(CheckpointError, match=r"config.json: field 'format' is 'other/9'"):
        load_policy(checkpoint)
    cfg.write_text(json.dumps({**data, "policy": {**data["policy"], "d_model": 64}}))
    with pytest.raises(CheckpointError, match="model.safetensors does not match"):
        load_policy(checkpoint)
    cfg.unlink()
    with pytest.raises(CheckpointError, match="config.json is missing"):
        load_policy(checkpoint)
    with pytest.raises(CheckpointError, match="is not a folder"):
        load_policy(tmp_path / "nowhere")


def test_resume_without_state(tmp_path, text_cache_dir):
    p, t = preset("smoke", "oft", train={"steps": 3, "warmup_steps": 1})
    with pytest.raises(CheckpointError, match="cannot resume from .*train_state.pt"):
        train_policy(smooth_set(), tmp_path / "none", p, t, text_cache_dir, resume=True,
                     progress=False)


def test_missing_mixture_and_bad_ratio(tmp_path):
    from finevla_pipeline.config import load_config
    from finevla_pipeline.train_data import build_training_set, policy_dir

    path = tmp_path / "finevla.yaml"
    path.write_text(yaml.safe_dump({"data_root": str(tmp_path / "data"), "sources": [
        {"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef"}]}))
    cfg = load_config(path)
    with pytest.raises(FileNotFoundError, match=r"mixtures/1:2/manifest.parquet: not found"):
        build_training_set(cfg.root, cfg, "1:2")
    with pytest.raises(ValueError, match=r"ratio '1-2': expected 'raw_only', 'fg_only' or"):
        policy_dir(cfg.root, "1-2", "oft")
    with pytest.raises(ValueError, match="unknown head 'act'"):
        policy_dir(cfg.root, "1:2", "act")


def test_device_names_and_a_missing_gpu(tmp_path, text_cache_dir):
    import torch

    from finevla_policy.config import resolve_device

    with pytest.raises(ValueError, match=r"train config: device 'gpu': expected cpu, cuda"):
        TrainConfig(device="gpu")
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    if torch.cuda.is_available():
        assert resolve_device("cuda") == "cuda"
        with pytest.raises(ValueError, match=r"'cuda:99': this machine has \d+ CUDA device"):
            resolve_device("cuda:99")
        return
    # no GPU here: cuda is refused before any work starts, naming the field
    p, t = preset("smoke", "oft", train={"steps": 3, "warmup_steps": 1, "device": "cuda"})
    with pytest.raises(ValueError, match=r"train config: device 'cuda': torch .* sees no "
                                         r"CUDA GPU"):
        train_policy(smooth_set(), tmp_path / "ck", p, t, text_cache_dir, progress=False)
    assert not (tmp_path / "ck").exists()
    # the paper preset asks for auto, so it still runs (on the CPU) where there is no GPU
    assert preset("paper")[1].device == "auto"


def test_a_folder_holding_another_seeds_run_is_named(tmp_path):
    # train.seeds decides which run lives where: a primary folder trained with seed 0 is not
    # seed 1's checkpoint when train.seeds is reordered to [1, 0]
    import json

    from finevla_pipeline.train_data import check_trainer_seed, trainer_seed

    ck = tmp_path / "policies" / "1:2" / "oft"
    check_trainer_seed(ck, 1)  # nothing there yet: nothing to contradict
    ck.mkdir(parents=True)
    (ck / "config.json").write_text(json.dumps({"train": {"seed": 0}}))
    assert trainer_seed(ck) == 0
    check_trainer_seed(ck, 0)
    with pytest.raises(ValueError, match=r"1:2/oft: holds the run of trainer seed 0, but "
                                         r"train.seeds puts seed 1 here"):
        check_trainer_seed(ck, 1)
