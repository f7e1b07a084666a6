"""The prepared device check (``python -m finevla_policy.device_check``) run here on the
CPU, so the script a GPU machine runs is itself tested: both heads learn the opposite
instructions, same-seed runs are bit-identical, a missing GPU exits 2 with the reason."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from finevla_policy import device_check


@pytest.mark.slow
def test_device_check_on_the_cpu(tmp_path):
    out = tmp_path / "check.json"
    code = device_check.main(["--device", "cpu", "--rates", "cpu", "--rate-steps", "3",
                              "--work", str(tmp_path / "work"), "--json", str(out)])
    rep = json.loads(out.read_text())
    assert code == 0 and rep["passed"] and rep["device"] == "cpu"
    assert [h["head"] for h in rep["heads"]] == ["oft", "flow"]
    for h in rep["heads"]:
        assert h["learned"] and h["left_max"] < -0.6 and h["right_min"] > 0.6, h
        assert h["repeatable"] and h["repeat_max_abs_diff"] == 0.0
    assert [r["preset"] for r in rep["rates"]] == ["cpu", "cpu"]
    assert all(r["device_steps_per_s"] > 0 for r in rep["rates"])


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_device_check_without_the_gpu_says_so():
    res = subprocess.run([sys.executable, "-m", "finevla_policy.device_check", "--device",
                          "cuda"], capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 2
    assert "--device 'cuda'" in res.stderr and "sees no CUDA GPU" in res.stderr
