"""A prepared check of one training device (``python -m finevla_policy.device_check
--device cuda``): what a machine with a GPU has to show before ``--device cuda`` is trusted.

For each head (OFT, flow matching) it trains the ``smoke`` model on the opposite-instructions
toy set (:func:`finevla_policy.toy.opposite_instructions_set`) twice with the same seed on
the device and once on the CPU, and reports:

- **learned**: the device's policy, loaded back on the device, moves left for "left" and
  right for "right" in the same state (every chunk value beyond +-0.6; the targets are +-1);
- **repeatable**: the two same-seed device runs give bit-identical weights (true on the CPU;
  on CUDA only with deterministic kernels, so it is reported, not required there);
- **vs CPU**: the largest weight difference and the final losses of device and CPU runs;
- **speed**: steps/s of the ``cpu`` and ``paper`` preset models on the device and on the CPU
  (random batches of the presets' sizes already on the device, state only: the model's and
  the optimiser's cost, no data loading).

Exit status 0 when every head learned (and, on the CPU, repeated bit for bit), 1 otherwise,
2 when the device does not exist here. ``--json PATH`` writes the report. CI runs it with
``--device cpu`` (tests/policy/test_device_check.py), so the script itself is tested; a GPU
run is one command: docs/training.md "Devices".
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HEAD_STEPS = {"oft": 250, "flow": 350}
FAST = {"warmup_steps": 10, "val_fraction": 0.0, "batch_size": 32, "lr": 3e-3}


def _train(head: str, device: str, out: Path, text_cache: Path, steps: int):
    from finevla_policy.config import preset
    from finevla_policy.toy import opposite_instructions_set
    from finevla_policy.train import train_policy

    p, t = preset("smoke", head, policy={"lang_dropout": 0.0},
                  train={**FAST, "steps": steps, "checkpoint_every": steps, "device": device})
    return train_policy(opposite_instructions_set(), out, p, t, text_cache, progress=False)


def _weights(folder: Path) -> dict[str, np.ndarray]:
    from safetensors.numpy import load_file

    return load_file(folder / "model.safetensors")


def _max_diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    return max(float(np.abs(a[k].astype(np.float64) - b[k]).max()) for k in a)


def _steer(folder: Path, device: str, text_cache: Path) -> dict[str, float]:
    from finevla_policy import load_policy
    from finevla_policy.toy import LEFT, RIGHT, opposite_instructions_set

    policy = load_policy(folder, device=device, text_cache_dir=text_cache)
    state = opposite_instructions_set().episodes[0].state[3]
    left = policy.predict_chunk(state, LEFT, seed=0)
    right = policy.predict_chunk(state, RIGHT, seed=0)
    return {"left_max": float(left.max()), "right_min": float(right.min()),
            "learned": bool((left < -0.6).all() and (right > 0.6).all())}


def check_head(head: str, device: str, work: Path, text_cache: Path,
               steps: int | None = None) -> dict[str, Any]:
    """Train ``head`` twice on ``device`` and once on the CPU; the comparison."""
    n = steps or HEAD_STEPS[head]
    runs = {}
    for name, dev in (("a", device), ("b", device), ("cpu", "cpu")):
        if name == "cpu" and device == "cpu":
            runs["cpu"] = runs["a"]
            continue
        res = _train(head, dev, work / head / name, text_cache, n)
        runs[name] = {"res": res, "weights": _weights(res.out_dir)}
    a = runs["a"]
    steer = _steer(a["res"].out_dir, device, text_cache)
    repeat = _max_diff(a["weights"], runs["b"]["weights"])
    return {"head": head, "device": device, "steps": n, **steer,
            "repeatable": repeat == 0.0, "repeat_max_abs_diff": repeat,
            "vs_cpu_max_abs_diff": _max_diff(a["weights"], runs["cpu"]["weights"]),
            "loss": a["res"].train_loss, "cpu_loss": runs["cpu"]["res"].train_loss}


def preset_rate(name: str, head: str, device: str, steps: int = 30) -> float:
    """Steps/s of preset ``name``'s model and optimiser on ``device`` (toy batches already in
    memory: the model's cost alone), after 5 warm-up steps."""
    import dataclasses

    import torch

    from finevla_policy.config import preset, resolve_device
    from finevla_policy.model import Batch, SteerableModel

    device = resolve_device(device, "device check")
    p, t = preset(name, head)
    p = dataclasses.replace(p, state_dim=3, action_dim=2,
                            state_layout={"proprio": [0, 2], "object": [2, 3]})
    model = SteerableModel(p).to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    b, length = t.batch_size, 32
    g = torch.Generator().manual_seed(0)
    batch = Batch(torch.randn(b, 3, generator=g), torch.randn(b, length, p.text_dim, generator=g),
                  torch.ones(b, length, dtype=torch.bool), torch.randn(b, p.text_dim, generator=g),
                  torch.randn(b, p.chunk_len, 2, generator=g),
                  torch.ones(b, p.chunk_len, dtype=torch.bool)).to(device)
    gen = torch.Generator(device).manual_seed(0)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        model.loss(batch, gen).backward()
        opt.step()

    for _ in range(5):
        step()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    _sync(device)
    return steps / (time.perf_counter() - t0)


def _sync(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize()


def run(device: str, work: Path, heads: tuple[str, ...] = ("oft", "flow"),
        steps: int | None = None, rates: tuple[str, ...] = ("cpu", "paper"),
        rate_steps: int = 30) -> dict[str, Any]:
    import torch

    from finevla_policy.config import resolve_device

    device = resolve_device(device, "device check: --device")
    text_cache = work / "text_cache"
    rep: dict[str, Any] = {"device": device, "torch": torch.__version__,
                           "cuda": torch.version.cuda,
                           "gpu": (torch.cuda.get_device_name(torch.device(device))
                                   if device.startswith("cuda") else None),
                           "heads": [check_head(h, device, work, text_cache, steps)
                                     for h in heads]}
    rep["rates"] = []
    for r in rates:
        for h in heads:
            dev = preset_rate(r, h, device, rate_steps)
            # the CPU reference: fewer steps (the paper preset takes seconds a step there)
            cpu = dev if device == "cpu" else preset_rate(r, h, "cpu", max(3, rate_steps // 5))
            rep["rates"].append({"preset": r, "head": h, "device_steps_per_s": dev,
                                 "cpu_steps_per_s": cpu})
    on_cpu = device == "cpu"
    rep["passed"] = all(h["learned"] and (h["repeatable"] or not on_cpu) for h in rep["heads"])
    return rep


def _print(rep: dict[str, Any]) -> None:
    print(f"device {rep['device']} ({rep['gpu'] or 'no GPU'}), torch {rep['torch']}, "
          f"CUDA build {rep['cuda']}")
    for h in rep["heads"]:
        print(f"  {h['head']:5s} learned {h['learned']} (left max {h['left_max']:+.2f}, right "
              f"min {h['right_min']:+.2f}); same seed bit-identical {h['repeatable']} "
              f"(max diff {h['repeat_max_abs_diff']:.2e}); vs CPU max weight diff "
              f"{h['vs_cpu_max_abs_diff']:.2e}, loss {h['loss']:.4f} vs {h['cpu_loss']:.4f}")
    for r in rep["rates"]:
        ratio = r["device_steps_per_s"] / r["cpu_steps_per_s"]
        print(f"  {r['preset']:5s} {r['head']:4s} {r['device_steps_per_s']:8.1f} steps/s on the "
              f"device, {r['cpu_steps_per_s']:7.1f} on the CPU ({ratio:.1f}x)")
    print("PASSED" if rep["passed"] else "FAILED")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m finevla_policy.device_check",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda", help="cuda (default), cuda:N, cpu or auto")
    ap.add_argument("--heads", default="oft,flow")
    ap.add_argument("--steps", type=int, default=0, help="0: 250 (OFT) / 350 (flow)")
    ap.add_argument("--rates", default="cpu,paper", help="presets to time ('' = none)")
    ap.add_argument("--rate-steps", type=int, default=30)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    ap.add_argument("--work", type=Path, default=None, help="folder for the runs (default: temp)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    import torch

    if a.threads:
        torch.set_num_threads(a.threads)
    try:
        with tempfile.TemporaryDirectory(prefix="finevla_device_check_") as tmp:
            rep = run(a.device, a.work or Path(tmp), tuple(h for h in a.heads.split(",") if h),
                      a.steps or None, tuple(r for r in a.rates.split(",") if r), a.rate_steps)
    except ValueError as exc:  # no such device here
        print(f"device check: {exc}", file=sys.stderr)
        return 2
    _print(rep)
    if a.json:
        from finevla_policy.storage import write_json

        write_json(rep, a.json)
    return 0 if rep["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
