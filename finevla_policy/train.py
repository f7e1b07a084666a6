"""Trainer: AdamW, linear warm-up + cosine decay, gradient clipping, validation loss on
held-out episodes, safetensors checkpoints, resume, loss curve (csv + png).

Seeded and deterministic on the CPU: the same TrainingSet, configs and seed give
bit-identical weights, and an interrupted run resumed from its checkpoint ends with the
weights of the uninterrupted one (numpy and torch RNG states travel in train_state.pt).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from finevla_policy import checkpoint as ck
from finevla_policy.config import PolicyConfig, TrainConfig, resolve_device
from finevla_policy.data import TrainingSet
from finevla_policy.loader import ChunkSampler, TextTable
from finevla_policy.model import SteerableModel, count_params
from finevla_policy.normalize import QuantileNorm
from finevla_policy.text import TextCache, encoder_id
from finevla_policy.vision import training_image_inputs


@dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    params: int
    steps: int
    train_loss: float
    val_loss: float | None
    steps_per_s: float
    samples_per_s: float
    seconds: float
    train_episodes: int
    val_episodes: int
    # steady state: steps/s over the last third of this run's steps (no first-step warm-up;
    # what LeRobot's log window reports), 0.0 when the run had under 3 steps
    tail_steps_per_s: float = 0.0


@dataclass
class _Setup:
    model: SteerableModel
    train: ChunkSampler
    val: ChunkSampler | None
    state_norm: QuantileNorm
    action_norm: QuantileNorm
    split: tuple[list[int], list[int]]


def split_episodes(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Held-out validation episodes: a seeded permutation; at least one when n >= 2 and
    val_fraction > 0, never all."""
    if n < 2 or val_fraction <= 0:
        return list(range(n)), []
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    perm = np.random.default_rng(seed + 7919).permutation(n)
    return sorted(perm[n_val:].tolist()), sorted(perm[:n_val].tolist())


def text_table(ts: TrainingSet, cache_dir: Path, max_tokens: int) -> TextTable:
    instructions = ts.instructions
    return TextTable.from_features(instructions, TextCache(cache_dir, max_tokens).get(instructions))


def _setup(ts: TrainingSet, pcfg: PolicyConfig, tcfg: TrainConfig, text: TextTable,
           images: list[np.ndarray] | None = None) -> _Setup:
    tr, va = split_episodes(len(ts.episodes), tcfg.val_fraction, tcfg.seed)
    s_norm = QuantileNorm.fit(np.concatenate([ts.episodes[i].state for i in tr]))
    a_norm = QuantileNorm.fit(np.concatenate([ts.episodes[i].action for i in tr]))
    pcfg.state_dim, pcfg.action_dim = ts.state_dim, ts.action_dim
    pcfg.state_layout = dict(ts.state_layout)
    torch.manual_seed(tcfg.seed)
    model = SteerableModel(pcfg)
    train = ChunkSampler(ts, tr, s_norm, a_norm, text, pcfg.chunk_len, images)
    val = ChunkSampler(ts, va, s_norm, a_norm, text, pcfg.chunk_len, images) if va else None
    return _Setup(model, train, val, s_norm, a_norm, (tr, va))


def lr_factor(step: int, tcfg: TrainConfig) -> float:
    """Linear warm-up to 1 over warmup_steps, then cosine down to min_lr_ratio."""
    if step < tcfg.warmup_steps:
        return (step + 1) / tcfg.warmup_steps
    span = max(1, tcfg.steps - tcfg.warmup_steps)
    prog = min(1.0, (step - tcfg.warmup_steps) / span)
    return tcfg.min_lr_ratio + (1 - tcfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * prog))


def _optimizer(model: torch.nn.Module, tcfg: TrainConfig):
    decay = [p for p in model.parameters() if p.ndim >= 2]
    rest = [p for p in model.parameters() if p.ndim < 2]
    # the fused kernel: one pass over all parameters (CPU and CUDA), ~2x faster steps here
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": tcfg.weight_decay},
                             {"params": rest, "weight_decay": 0.0}], lr=tcfg.lr, fused=True)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, tcfg))
    return opt, sched


@torch.no_grad()
def validate(model: SteerableModel, sampler: ChunkSampler, tcfg: TrainConfig) -> float:
    """Mean loss over ``val_batches`` fixed batches (own seeded RNGs: the training RNG
    streams are untouched)."""
    was = model.training
    model.eval()
    rng = np.random.default_rng(tcfg.seed + 1)
    gen = torch.Generator(tcfg.device).manual_seed(tcfg.seed + 1)
    losses = [float(model.loss(sampler.sample(rng, tcfg.batch_size).to(tcfg.device), gen))
              for _ in range(tcfg.val_batches)]
    model.train(was)
    return float(np.mean(losses))


@dataclass
class _Loop:
    step: int
    rng: np.random.Generator
    gen: torch.Generator
    log: list[dict]


def _fresh_loop(tcfg: TrainConfig) -> _Loop:
    gen = torch.Generator(tcfg.device).manual_seed(tcfg.seed)
    return _Loop(0, np.random.default_rng(tcfg.seed), gen, [])


def _resume(out_dir: Path, s: _Setup, opt, sched, tcfg: TrainConfig) -> _Loop:
    state = ck.load_train_state(out_dir)
    s.model.load_state_dict(ck.load_weights(out_dir / ck.MODEL_FILE))
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["torch_rng"])
    loop = _fresh_loop(tcfg)
    loop.gen.set_state(state["torch_gen"])
    loop.rng.bit_generator.state = state["numpy_rng"]
    loop.step, loop.log = int(state["step"]), list(state["log"])
    return loop


def _config_json(s: _Setup, ts: TrainingSet, tcfg: TrainConfig, step: int) -> dict:
    p = s.model.cfg
    return {
        "format": ck.FORMAT, "head": p.head, "chunk_len": p.chunk_len,
        "exec_horizon": p.exec_horizon, "state_dim": p.state_dim, "action_dim": p.action_dim,
        "observation": {"state_layout": p.state_layout, "camera": p.camera},
        "action_names": list(ts.action_names), "text_encoder": encoder_id(),
        "params": count_params(s.model), "step": step, "source": ts.source,
        "policy": p.to_dict(), "train": tcfg.to_dict(),
        "episodes": {"train": [ts.episodes[i].episode_id for i in s.split[0]],
                     "val": [ts.episodes[i].episode_id for i in s.split[1]]},
    }


def _save(out_dir: Path, s: _Setup, ts, tcfg, loop: _Loop, opt, sched, final: bool) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    ck.save_weights(s.model, out_dir / ck.MODEL_FILE)
    ck.write_norms(out_dir, s.state_norm, s.action_norm)
    ck.save_train_state(out_dir, {
        "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "step": loop.step,
        "torch_rng": torch.get_rng_state(), "torch_gen": loop.gen.get_state(),
        "numpy_rng": loop.rng.bit_generator.state, "log": loop.log})
    ck.write_loss_csv(out_dir, loop.log)
    from finevla_policy.storage import write_json

    write_json(_config_json(s, ts, tcfg, loop.step), out_dir / ck.CONFIG_FILE)
    if final and loop.log:
        ck.write_loss_png(out_dir, loop.log, f"{s.model.cfg.head} · {out_dir.parent.name}")


def _step(s: _Setup, opt, sched, loop: _Loop, tcfg: TrainConfig) -> float:
    batch = s.train.sample(loop.rng, tcfg.batch_size).to(tcfg.device)
    loss = s.model.loss(batch, loop.gen)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(s.model.parameters(), tcfg.grad_clip)
    opt.step()
    sched.step()
    return float(loss.detach())


def train_policy(ts: TrainingSet, out_dir: Path | str, pcfg: PolicyConfig, tcfg: TrainConfig,
                 text_cache_dir: Path | str, *, resume: bool = False, progress: bool = True,
                 stop_after: int | None = None,
                 image_cache_dir: Path | str | None = None) -> TrainResult:
    """Train (or resume) into ``out_dir``. ``stop_after`` ends the run early at that step
    with a checkpoint, as an interruption would (the schedule still spans ``tcfg.steps``).
    Camera path: the frozen encoder's features are cached in ``image_cache_dir`` (default:
    ``image_features/`` next to the text cache) before the loop starts."""
    from tqdm.auto import tqdm

    out_dir = Path(out_dir)
    tcfg = dataclasses.replace(tcfg, device=resolve_device(tcfg.device, "train config: device"))
    if tcfg.threads:
        torch.set_num_threads(tcfg.threads)
    text = text_table(ts, Path(text_cache_dir), pcfg.max_text_tokens)
    img_cache = Path(image_cache_dir or Path(text_cache_dir).parent / "image_features")
    images = training_image_inputs(ts, pcfg, img_cache, tcfg.device, progress)
    s = _setup(ts, pcfg, tcfg, text, images)
    s.model.to(tcfg.device).train()
    opt, sched = _optimizer(s.model, tcfg)
    loop = _resume(out_dir, s, opt, sched, tcfg) if resume else _fresh_loop(tcfg)
    end = min(tcfg.steps, stop_after or tcfg.steps)
    start, t0 = loop.step, time.perf_counter()
    stamps: list[float] = []
    bar = tqdm(total=end, initial=start, disable=not progress, desc=f"train {pcfg.head}")
    while loop.step < end:
        loss = _step(s, opt, sched, loop, tcfg)
        loop.step += 1
        stamps.append(time.perf_counter())
        row = {"step": loop.step, "train_loss": loss, "lr": sched.get_last_lr()[0],
               "val_loss": None}
        if s.val is not None and (loop.step % tcfg.val_every == 0 or loop.step == tcfg.steps):
            row["val_loss"] = validate(s.model, s.val, tcfg)
        loop.log.append(row)
        bar.update(1)
        if loop.step % 10 == 0 or loop.step == end:
            rate = (loop.step - start) / max(time.perf_counter() - t0, 1e-9)
            bar.set_postfix(loss=f"{loss:.4f}", steps_s=f"{rate:.1f}")
        if loop.step % tcfg.checkpoint_every == 0 and loop.step < end:
            _save(out_dir, s, ts, tcfg, loop, opt, sched, final=False)
    bar.close()
    seconds = time.perf_counter() - t0
    _save(out_dir, s, ts, tcfg, loop, opt, sched, final=True)
    return _result(out_dir, s, loop, tcfg, seconds, loop.step - start, _tail_rate(stamps))


def _tail_rate(stamps: list[float]) -> float:
    """Steps/s over the last third of the steps (from the stamp before the window)."""
    n = len(stamps) // 3
    if n < 1:
        return 0.0
    return n / max(stamps[-1] - stamps[-n - 1], 1e-9)


def _result(out_dir, s: _Setup, loop: _Loop, tcfg, seconds: float, done: int,
            tail_rate: float = 0.0) -> TrainResult:
    vals = [r["val_loss"] for r in loop.log if r.get("val_loss") is not None]
    tail = [r["train_loss"] for r in loop.log[-max(1, min(20, len(loop.log))):]]
    rate = done / seconds if seconds > 0 else 0.0
    return TrainResult(out_dir, count_params(s.model), loop.step,
                       float(np.mean(tail)) if tail else float("nan"),
                       vals[-1] if vals else None, rate, rate * tcfg.batch_size, seconds,
                       len(s.split[0]), len(s.split[1]), tail_rate)
