"""Checkpoint folder ``policies/<ratio>/<head>/``:

- ``model.safetensors``: the weights
- ``config.json``: format, head, sizes, chunk_len / exec_horizon, state/action dims, the
  observation layout, the text encoder id, the train config, step, train/val episode ids
- ``normalization.json``: quantile bounds of state and action (``lo``/``hi`` per dim)
- ``loss.csv`` (step, train_loss, val_loss, lr) and ``loss.png``
- ``train_state.pt``: optimizer, scheduler, RNG states and the loss log (for ``--resume``)
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from finevla_policy.normalize import QuantileNorm
from finevla_policy.storage import atomic_path, write_bytes, write_json

FORMAT = "finevla-policy/1"
MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
NORM_FILE = "normalization.json"
STATE_FILE = "train_state.pt"
LOSS_CSV = "loss.csv"
LOSS_PNG = "loss.png"


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be read (names the file and what is wrong)."""


def save_weights(model: torch.nn.Module, path: Path) -> None:
    from safetensors.torch import save_file

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(path) as tmp:
        save_file(state, str(tmp), metadata={"format": FORMAT})
        os.chmod(tmp, 0o644)  # safetensors re-creates the file with mkstemp's 0600


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    if not path.is_file():
        raise CheckpointError(f"checkpoint: {path} is missing")
    try:
        return load_file(str(path))
    except Exception as exc:  # safetensors raises its own SafetensorError / OSError
        raise CheckpointError(f"checkpoint: {path} is not a readable safetensors file "
                              f"({type(exc).__name__}: {exc})") from exc


def read_config(folder: Path) -> dict[str, Any]:
    path = folder / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"checkpoint: {path} is missing (is {folder} a policy folder?)")
    try:
        cfg = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"checkpoint: {path} is not valid JSON ({exc})") from exc
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        got = cfg.get("format") if isinstance(cfg, dict) else type(cfg).__name__
        raise CheckpointError(f"checkpoint: {path}: field 'format' is {got!r}, "
                              f"expected {FORMAT!r}")
    for key in ("policy", "train"):
        if not isinstance(cfg.get(key), dict):
            raise CheckpointError(f"checkpoint: {path}: field {key!r} missing or not an object")
    return cfg


def read_norms(folder: Path) -> tuple[QuantileNorm, QuantileNorm]:
    path = folder / NORM_FILE
    if not path.is_file():
        raise CheckpointError(f"checkpoint: {path} is missing")
    try:
        d = json.loads(path.read_text())
        return (QuantileNorm.from_dict(d["state"], f"{path}: state"),
                QuantileNorm.from_dict(d["action"], f"{path}: action"))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint: {path}: {exc}") from exc


def write_norms(folder: Path, state: QuantileNorm, action: QuantileNorm) -> None:
    write_json({"state": state.to_dict(), "action": action.to_dict()}, folder / NORM_FILE)


def write_loss_csv(folder: Path, log: list[dict[str, float]]) -> None:
    lines = ["step,train_loss,val_loss,lr"]
    for r in log:
        val = "" if r.get("val_loss") is None else f"{r['val_loss']:.6g}"
        lines.append(f"{int(r['step'])},{r['train_loss']:.6g},{val},{r['lr']:.6g}")
    write_bytes(("\n".join(lines) + "\n").encode(), folder / LOSS_CSV)


def write_loss_png(folder: Path, log: list[dict[str, float]], title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    steps = [r["step"] for r in log]
    ax.plot(steps, [r["train_loss"] for r in log], lw=0.8, alpha=0.6, label="train")
    val = [(r["step"], r["val_loss"]) for r in log if r.get("val_loss") is not None]
    if val:
        ax.plot(*zip(*val), "o-", ms=3, label="validation")
    ax.set(xlabel="step", ylabel="loss", title=title, yscale="log")
    ax.legend()
    fig.tight_layout()
    path = folder / LOSS_PNG
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


def save_train_state(folder: Path, state: dict[str, Any]) -> None:
    with atomic_path(folder / STATE_FILE) as tmp:
        torch.save(state, tmp)


def load_train_state(folder: Path) -> dict[str, Any]:
    path = folder / STATE_FILE
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CheckpointError(f"checkpoint: cannot resume from {path} "
                              f"({type(exc).__name__}: {exc})") from exc
