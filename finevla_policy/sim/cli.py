"""``finevla sim ...``: list, generate, render and measure the steerability suite.

    finevla sim list
    finevla sim generate --task color --task rotate --episodes 6 --seed 0 --out DIR \
        [--cameras base_camera side_camera | --cameras none] [--image-size 128]
    finevla sim render DIR --episode K [--out PNG] [--frames 8] [--camera base_camera]
    finevla sim success [--task ...] [--episodes 20] [--seed 0]   # success rate per variant
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _tasks_arg(values: list[str] | None) -> list[str]:
    out: list[str] = []
    for v in values or []:
        out += [x for x in v.split(",") if x]
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="finevla sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="tasks, variants and instructions")
    g = sub.add_parser("generate", help="record scripted demos as a LeRobot v3.0 dataset")
    g.add_argument("--task", action="append", help="task name or env id (repeat or comma list); "
                   "default: every single-arm task")
    g.add_argument("--episodes", type=int, default=6, help="episodes per variant")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", type=Path, required=True)
    g.add_argument("--cameras", nargs="*", default=["base_camera"],
                   help="camera names (base_camera, side_camera) or 'none' for state only")
    g.add_argument("--image-size", type=int, default=128)
    g.add_argument("--source", default="sim", help="source name used in episode ids")
    g.add_argument("--retry-rate", type=float, default=0.15)
    r = sub.add_parser("render", help="write a PNG frame strip of one episode")
    r.add_argument("dir", type=Path)
    r.add_argument("--episode", type=int, required=True)
    r.add_argument("--out", type=Path)
    r.add_argument("--frames", type=int, default=8)
    r.add_argument("--camera")
    s = sub.add_parser("success", help="run scripted demos (no recording): success per variant")
    s.add_argument("--task", action="append")
    s.add_argument("--episodes", type=int, default=20)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", type=Path, help="also write the figures here")
    return p


def _list() -> int:
    from finevla_policy.sim.tasks import TASKS

    for t in TASKS:
        kind = "two arms" if t.bimanual else "one arm"
        print(f"{t.env_id} ({t.name}, {kind}): raw: {t.raw_instruction!r}")
        for v in t.variants:
            ood = "  [OOD]" if v.ood else ""
            print(f"    {v.name:<20} {v.factor:<9} {v.fg_instruction}{ood}")
    return 0


def _generate(a) -> int:
    from finevla_policy.sim.dataset import MANIFEST, generate_dataset
    from finevla_policy.sim.spec import GenerationSpec as SimSpec

    cams = [] if a.cameras in ([], ["none"]) else list(a.cameras)
    spec = SimSpec(tasks=_tasks_arg(a.task), episodes_per_variant=a.episodes, seed=a.seed,
                   cameras=cams, image_size=a.image_size, options={"retry_rate": a.retry_rate})
    out = generate_dataset(spec, a.out, source=a.source, progress=True)
    m = json.loads((out / MANIFEST).read_text())
    print(f"{out}: {m['episodes']} episodes, {m['frames']} frames, {m['seconds']} s")
    for k, v in m["success_rate"].items():
        print(f"  {k:<40} success {v:.2f}")
    return 0


def _render(a) -> int:
    from finevla_policy.sim.render import frame_strip

    path = frame_strip(a.dir, a.episode, a.out, n_frames=a.frames, camera=a.camera)
    print(path)
    return 0


def _success(a) -> int:
    from finevla_policy.sim.evaluate import success_rates

    t0 = time.perf_counter()
    rates = success_rates(_tasks_arg(a.task) or None, a.episodes, a.seed, progress=True)
    for k, v in rates.items():
        print(f"{k:<40} {v['success']:>3}/{v['n']:<3} = {v['rate']:.3f}   "
              f"detectors agree on {v['agree']}/{v['success']}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    if a.json:
        a.json.write_text(json.dumps(rates, indent=2) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return {"list": lambda: _list(), "generate": lambda: _generate(a),
                "render": lambda: _render(a), "success": lambda: _success(a)}[a.cmd]()
    except (KeyError, ValueError, FileNotFoundError) as err:
        print(f"finevla sim {a.cmd}: {err}", file=sys.stderr)
        return 2
