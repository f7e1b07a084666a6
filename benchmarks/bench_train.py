"""Policy training throughput: our data path and trainer vs LeRobot's, same run, same cores.

    .venv/bin/python benchmarks/bench_train.py [--dataset DIR] [--state-dataset DIR]
        [--work /tmp/finevla_bench_train] [--batch-size 64] [--batches 30] [--steps 150]
        [--workers 2] [--threads 1] [--skip-lerobot-train] [--json out.json]

1. Data path (target >= 10x): samples/s of our loader (in-memory chunk sampler + the
   content-hashed uint8 frame cache, one 128 px camera) vs ``LeRobotDataset`` + torch
   ``DataLoader`` (action chunk via ``delta_timestamps``, video decoded per sample) on the
   same LeRobot v3.0 dataset (``--dataset``: e.g. a ``finevla mixtures export``; default: a
   generated sim dataset, one task, one 128 px camera).
2. Training (target >= 2x): samples/s of the ``cpu`` preset (state only) vs ``lerobot-train``
   of ACT sized to a similar parameter count (d128, 2 encoder / 1 decoder layers, no VAE,
   chunk 16), same batch size, on the state-only twin of the dataset (``--state-dataset``;
   default: the same sim spec without a camera, so ACT does not add a ResNet).
   LeRobot's figure is batch / (updt_s + data_s) from its last log window (the last third
   of the steps, ``--log_freq`` = steps / 3); ours is the same window, steps x batch over
   the wall time of the last third of the steps (``TrainResult.tail_steps_per_s``). Ours
   over the whole loop, first steps included, is printed beside it.

3. ``--step-costs``: ms per cpu-preset training step on synthetic batches (batch 64, 44-d
   state, one thread; configurations interleaved, median of 4 x 15 steps): the text width
   the TextResampler attends over (128 / 192 / 256 real tokens, both heads), and the camera
   path (frozen EfficientNet-Lite0 features at 96 px, small_cnn at 64 / 96 px) vs state only;
   plus the frozen encoder's feature throughput. ``--step-costs-only`` runs just that.

A benchmark, not a timed test: on a shared machine compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl
import torch

CHUNK = 16


def sim_dataset(out: Path, cameras: list[str], episodes: int) -> Path:
    from finevla_policy.sim.dataset import generate_dataset
    from finevla_policy.sim.spec import GenerationSpec

    spec = GenerationSpec(tasks=["FineVLA-Approach-v1"], episodes_per_variant=episodes,
                          seed=0, cameras=cameras, image_size=128)
    return generate_dataset(spec, out, source="bench", progress=True)


def training_set(dataset: Path):
    """TrainingSet straight from a LeRobot dataset: state = observation.state (+ environment
    state), action = action, instruction = the episode's task."""
    from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet

    files = sorted((dataset / "data").rglob("*.parquet"))
    df = pl.concat([pl.read_parquet(f) for f in files]).sort("index")
    tasks = pl.read_parquet(dataset / "meta" / "tasks.parquet")
    names = dict(zip(tasks["task_index"].to_list(), tasks["task"].to_list(), strict=True))
    cols = ["observation.state"] + (["observation.environment_state"]
                                    if "observation.environment_state" in df.columns else [])
    eps, rows = [], []
    for (e,), g in df.group_by(["episode_index"], maintain_order=True):
        state = np.concatenate([np.stack(g[c].to_numpy()) for c in cols], 1).astype(np.float32)
        eps.append(EpisodeArrays(f"bench/{e}", state,
                                 np.stack(g["action"].to_numpy()).astype(np.float32)))
        rows.append(ManifestRow(len(eps) - 1, str(names.get(int(g["task_index"][0]), "")), 1.0))
    return TrainingSet(eps, rows, {}, [], "bench")


def bench_ours_data(dataset: Path, video_key: str, work: Path, batch: int, batches: int
                    ) -> dict:
    from finevla_policy.frames import build_frame_cache, open_frame_cache
    from finevla_policy.loader import ChunkSampler
    from finevla_policy.normalize import QuantileNorm
    from finevla_policy.train import text_table

    ts = training_set(dataset)
    t0 = time.perf_counter()
    frames = open_frame_cache(build_frame_cache(dataset, video_key, 128, work / "frames"))
    cache_s = time.perf_counter() - t0
    text = text_table(ts, work / "text", 128)
    allst = np.concatenate([e.state for e in ts.episodes])
    alla = np.concatenate([e.action for e in ts.episodes])
    # the trainer's camera path (small_cnn): per-episode uint8 frames [T, 1, 3, 128, 128]
    # (episodes are in dataset index order, so the cache rows split by episode length)
    ends = np.cumsum([len(e.state) for e in ts.episodes])[:-1]
    images = np.split(np.asarray(frames)[:, None], ends)
    sampler = ChunkSampler(ts, list(range(len(ts.episodes))), QuantileNorm.fit(allst),
                           QuantileNorm.fit(alla), text, CHUNK, images)
    out = {"frame_cache_build_s": cache_s}
    for name, to_float in (("samples_per_s", False), ("samples_per_s_float", True)):
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for _ in range(batches):
            b = sampler.sample(rng, batch)
            img = b.images  # uint8 [B, 1, 3, 128, 128]
            if to_float:  # what LeRobot hands over; our loop does this on the device
                img = img.float().div_(255)
            assert img.shape == (batch, 1, 3, 128, 128) and b.action.shape[1] == CHUNK
        out[name] = batch * batches / (time.perf_counter() - t0)
    return out


def bench_lerobot_data(dataset: Path, video_key: str, batch: int, batches: int,
                       workers: int) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    fps = json.loads((dataset / "meta" / "info.json").read_text())["fps"]
    ds = LeRobotDataset("finevla/bench", root=dataset,
                        delta_timestamps={"action": [k / fps for k in range(CHUNK)]})
    loader = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True,
                                         num_workers=workers, drop_last=True,
                                         persistent_workers=workers > 0)
    it, n = iter(loader), 0
    next(it)  # worker start-up and first decode are not counted
    t0 = time.perf_counter()
    while n < batches:
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        assert b[video_key].shape[-1] == 128 and b["action"].shape[1] == CHUNK
        n += 1
    dt = time.perf_counter() - t0
    return {"samples_per_s": batch * batches / dt, "workers": workers}


def bench_ours_train(dataset: Path, work: Path, batch: int, steps: int) -> dict:
    from finevla_policy.config import preset
    from finevla_policy.train import train_policy

    p, t = preset("cpu", "oft", train={"steps": steps, "batch_size": batch,
                                       "warmup_steps": min(10, steps), "val_fraction": 0.0,
                                       "checkpoint_every": steps})
    res = train_policy(training_set(dataset), work / "ours_oft", p, t, work / "text",
                       progress=False)
    # like for like with LeRobot's figure (its last log window): the last third of the steps
    return {"samples_per_s": res.tail_steps_per_s * batch, "steps_per_s": res.tail_steps_per_s,
            "samples_per_s_whole_loop": res.samples_per_s, "params": res.params}


ACT_ARGS = ["--policy.type=act", "--policy.pretrained_backbone_weights=null",
            "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.use_vae=false",
            "--policy.dim_model=128", "--policy.n_heads=4", "--policy.dim_feedforward=512",
            "--policy.n_encoder_layers=2", "--policy.n_decoder_layers=1",
            f"--policy.chunk_size={CHUNK}", "--policy.n_action_steps=8"]


def bench_lerobot_train(dataset: Path, work: Path, batch: int, steps: int, threads: int
                        ) -> dict:
    out = work / "lerobot_act"
    if out.exists():
        import shutil

        shutil.rmtree(out)
    exe = str(Path(sys.executable).with_name("lerobot-train"))
    cmd = [exe, "--dataset.repo_id=finevla/bench_state", f"--dataset.root={dataset}",
           *ACT_ARGS, "--wandb.enable=false", f"--steps={steps}", f"--batch_size={batch}",
           "--num_workers=0", "--save_checkpoint=false", f"--log_freq={max(1, steps // 3)}",
           f"--output_dir={out}"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1",
           "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600,
                          check=False)
    log = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train failed ({proc.returncode}):\n{log[-3000:]}")
    windows = re.findall(r"updt_s:([0-9.]+) data_s:([0-9.]+)", log)
    params = re.search(r"num_learnable_params=(\d+)", log)
    u, d = (float(x) for x in windows[-1])
    return {"samples_per_s": batch / (u + d), "updt_s": u, "data_s": d,
            "params": int(params.group(1)) if params else None}


def bench_sweep(config: str, ratio: str, steps: int, batch: int) -> dict:
    """cpu-preset steps/s of both heads on a real mixture (FG instruction lengths matter:
    they set the trunk's sequence length), projected to the 14-policy sweep."""
    from finevla_pipeline.config import load_config
    from finevla_pipeline.train_data import build_training_set
    from finevla_policy.config import PRESETS, preset
    from finevla_policy.train import train_policy

    cfg = load_config(config)
    ts = build_training_set(cfg.root, cfg, ratio)
    full = PRESETS["cpu"]["train"]["steps"]
    out = {"ratio": ratio, "episodes": len(ts.episodes), "preset_steps": full}
    for head in ("oft", "flow"):
        p, t = preset("cpu", head, train={"steps": steps, "batch_size": batch,
                                          "warmup_steps": min(10, steps), "val_every": steps,
                                          "checkpoint_every": steps})
        work = Path(cfg.root) / "bench_sweep" / head
        res = train_policy(ts, work, p, t, Path(cfg.root) / "cache" / "text", progress=False)
        out[head] = {"steps_per_s": res.steps_per_s, "params": res.params}
    per = {h: full / out[h]["steps_per_s"] for h in ("oft", "flow")}
    out["projected_sweep_h"] = 7 * (per["oft"] + per["flow"]) / 3600
    return out


def _cost_setup(head: str, over: dict, batch: int = 64, ds: int = 44, da: int = 16,
                text_len: int = 128):
    from finevla_policy.config import preset
    from finevla_policy.model import Batch, SteerableModel
    from finevla_policy.train import _optimizer

    p, t = preset("cpu", head, policy=over)
    p.state_dim, p.action_dim, p.state_layout = ds, da, {"proprio": [0, 30], "object": [30, ds]}
    torch.manual_seed(0)
    model = SteerableModel(p).train()
    opt, _ = _optimizer(model, t)
    enc, size = over.get("image_encoder"), over.get("image_size", 96)
    img = (torch.randint(0, 255, (batch, 1, 3, size, size), dtype=torch.uint8)
           if enc == "small_cnn" else torch.randn(batch, 1, 4, 1280).half()
           if enc == "efficientnet_lite0" else None)
    text_len = over.get("max_text_tokens", text_len)
    b = Batch(torch.randn(batch, ds), torch.randn(batch, text_len, 384),
              torch.ones(batch, text_len, dtype=torch.bool), torch.randn(batch, 384),
              torch.randn(batch, p.chunk_len, da), torch.ones(batch, p.chunk_len, dtype=torch.bool),
              img)
    return model, opt, b, torch.Generator().manual_seed(0)


def _ms_per_step(model, opt, batch, gen, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        loss = model.loss(batch, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
    return (time.perf_counter() - t0) / n * 1000


def _interleaved(setups: dict, reps: int = 4, n: int = 15) -> dict:
    for s in setups.values():
        _ms_per_step(*s, 2)
    runs: dict = {k: [] for k in setups}
    for _ in range(reps):
        for k, s in setups.items():
            runs[k].append(_ms_per_step(*s, n))
    return {k: float(np.median(v)) for k, v in runs.items()}


def bench_step_costs() -> dict:
    from finevla_policy.vision import FrozenImageEncoder

    out: dict = {}
    for head in ("oft", "flow"):
        ms = _interleaved({w: _cost_setup(head, {"max_text_tokens": w}) for w in (128, 192, 256)})
        out[f"text_tokens_{head}"] = {w: {"ms": round(v, 1), "vs_128": round(v / ms[128], 3)}
                                      for w, v in ms.items()}
    cams = {"state": {}, "efficientnet_lite0_96": {"image_encoder": "efficientnet_lite0"},
            "small_cnn_64": {"image_encoder": "small_cnn", "image_size": 64},
            "small_cnn_96": {"image_encoder": "small_cnn", "image_size": 96}}
    ms = _interleaved({k: _cost_setup("oft", {**({"cameras": ["c"]} if v else {}), **v})
                       for k, v in cams.items()})
    out["camera_oft"] = {k: {"ms": round(v, 1), "vs_state": round(v / ms["state"], 2)}
                         for k, v in ms.items()}
    for size in (96, 128):
        enc = FrozenImageEncoder(size, 2)
        px = np.random.default_rng(0).integers(0, 255, (128, 3, size, size)).astype(np.uint8)
        enc.encode(px[:8])
        t0 = time.perf_counter()
        enc.encode(px)
        out[f"efficientnet_frames_per_s_{size}"] = round(128 / (time.perf_counter() - t0), 1)
    return out


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", type=Path, help="LeRobot v3.0 dataset with a 128 px camera")
    p.add_argument("--state-dataset", type=Path, help="the same episodes without a camera")
    p.add_argument("--camera", default="observation.images.base_camera")
    p.add_argument("--work", type=Path, default=Path("/tmp/finevla_bench_train"))
    p.add_argument("--episodes", type=int, default=3, help="sim episodes per variant")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--batches", type=int, default=30)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--workers", type=int, default=2, help="DataLoader workers (LeRobot)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads of both trainers (lerobot-train via OMP_NUM_THREADS)")
    p.add_argument("--skip-lerobot-train", action="store_true")
    p.add_argument("--sweep-config", help="pipeline config whose mixture --sweep-ratio to time")
    p.add_argument("--sweep-ratio", default="1:2")
    p.add_argument("--step-costs", action="store_true",
                   help="also time text widths and the camera path per training step")
    p.add_argument("--step-costs-only", action="store_true")
    p.add_argument("--json", type=Path)
    return p.parse_args()


def main() -> int:
    a = _args()
    torch.set_num_threads(a.threads)
    a.work.mkdir(parents=True, exist_ok=True)
    if a.step_costs_only:
        res = {"step_costs": bench_step_costs()}
        print(json.dumps(res, indent=2))
        if a.json:
            a.json.write_text(json.dumps(res, indent=2))
        return 0
    cam = a.dataset or sim_dataset(a.work / "sim_cam", ["base_camera"], a.episodes)
    state = a.state_dataset or sim_dataset(a.work / "sim_state", [], a.episodes)
    res: dict = {"threads": a.threads, "batch_size": a.batch_size, "dataset": str(cam)}
    res["ours_data"] = bench_ours_data(cam, a.camera, a.work, a.batch_size, a.batches)
    res["lerobot_data"] = bench_lerobot_data(cam, a.camera, a.batch_size,
                                             max(3, a.batches // 10), a.workers)
    res["data_ratio"] = res["ours_data"]["samples_per_s"] / res["lerobot_data"]["samples_per_s"]
    res["data_ratio_float"] = (res["ours_data"]["samples_per_s_float"]
                               / res["lerobot_data"]["samples_per_s"])
    print(f"data path: ours {res['ours_data']['samples_per_s']:.0f} samples/s (uint8 frames; "
          f"{res['ours_data']['samples_per_s_float']:.0f} with the float conversion), "
          f"LeRobotDataset+DataLoader({a.workers} workers) "
          f"{res['lerobot_data']['samples_per_s']:.0f} samples/s -> {res['data_ratio']:.1f}x "
          f"({res['data_ratio_float']:.1f}x float) (target >= 10x)", flush=True)
    res["ours_train"] = bench_ours_train(state, a.work, a.batch_size, a.steps)
    if not a.skip_lerobot_train:
        res["lerobot_train"] = bench_lerobot_train(state, a.work, a.batch_size, a.steps,
                                                   a.threads)
        # A-B-A: ours again after lerobot-train, so a load change on the shared machine
        # between the two timings shows (the ratio uses the mean of both of ours)
        res["ours_train_after"] = bench_ours_train(state, a.work, a.batch_size, a.steps)
        ours = [res[k]["samples_per_s"] for k in ("ours_train", "ours_train_after")]
        res["train_ratio"] = float(np.mean(ours)) / res["lerobot_train"]["samples_per_s"]
        res["train_ratio_range"] = [o / res["lerobot_train"]["samples_per_s"] for o in ours]
        whole = [res[k]["samples_per_s_whole_loop"] for k in ("ours_train", "ours_train_after")]
        res["train_ratio_whole_loop"] = (float(np.mean(whole))
                                         / res["lerobot_train"]["samples_per_s"])
        print(f"training: ours cpu preset {np.mean(ours):.0f} samples/s (before/after "
              f"{ours[0]:.0f}/{ours[1]:.0f}) "
              f"({res['ours_train']['params']} params), lerobot-train ACT "
              f"{res['lerobot_train']['samples_per_s']:.0f} samples/s "
              f"({res['lerobot_train']['params']} params) -> {res['train_ratio']:.2f}x "
              "(target >= 2x; both the last third of the steps); ours over the whole loop "
              f"incl. the first steps {np.mean(whole):.0f} samples/s -> "
              f"{res['train_ratio_whole_loop']:.2f}x", flush=True)
    if a.sweep_config:
        res["sweep"] = bench_sweep(a.sweep_config, a.sweep_ratio, a.steps, a.batch_size)
        s = res["sweep"]
        print(f"sweep: cpu preset oft {s['oft']['steps_per_s']:.1f} steps/s, flow "
              f"{s['flow']['steps_per_s']:.1f} steps/s on mixture {s['ratio']} -> 14 "
              f"policies x {s['preset_steps']} steps ~ {s['projected_sweep_h']:.2f} h")
    if a.step_costs:
        res["step_costs"] = bench_step_costs()
    if a.json:
        a.json.write_text(json.dumps(res, indent=2, default=str))
    print(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
