"""``finevla train``: train one steerable policy on a training mixture.

    finevla train --ratio 1:2 --head oft [--preset cpu] [--steps N] [--batch-size B]
                  [--device cuda] [--threads T] [--seed K] [--resume]
                  [--camera base_camera --image-encoder small_cnn|efficientnet_lite0
                   --image-size 96]

Writes ``<data_root>/policies/<ratio>/<head>/`` (same as materializing the
``policy_checkpoints`` partition, without a Dagster run), or with ``--seed K`` other than the
first of ``train.seeds`` the replicate ``policies/<ratio>/seeds/<K>/<head>/``. ``--config PATH`` picks the
pipeline config (default: $FINEVLA_CONFIG or finevla.yaml).
"""

from __future__ import annotations

import argparse
import json
import sys

from finevla_pipeline.config import ConfigError, load_config


def _parser() -> argparse.ArgumentParser:
    from finevla_policy.config import PRESETS
    from finevla_policy.heads import head_names

    p = argparse.ArgumentParser(prog="finevla train", description=__doc__.split("\n")[0])
    p.add_argument("--config", default=None, help="pipeline config (default: $FINEVLA_CONFIG)")
    p.add_argument("--ratio", required=True, help="mixture ratio key, e.g. 1:2, raw_only")
    p.add_argument("--head", required=True, choices=head_names())
    p.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    p.add_argument("--steps", type=int, default=0, help="override the preset's steps")
    p.add_argument("--batch-size", type=int, default=0)
    p.add_argument("--device", default="",
                   help="cpu (default), cuda, cuda:N, or auto (cuda where torch sees a GPU, "
                        "else cpu)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument("--seed", type=int, default=None,
                   help="trainer seed (default: the first of train.seeds, else train.seed)")
    p.add_argument("--resume", action="store_true", help="continue from train_state.pt")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--camera", action="append", default=[],
                   help="camera path: a camera of the source dataset (repeatable), e.g. "
                        "base_camera; needs --image-encoder")
    p.add_argument("--image-encoder", default="",
                   choices=["", "none", "small_cnn", "efficientnet_lite0"])
    p.add_argument("--image-size", type=int, default=0, help="frame size in px (64-128)")
    return p


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    from finevla_pipeline.config import config_path_from_env
    from finevla_pipeline.mixtures.ratios import parse_ratio
    from finevla_pipeline.train_data import policy_overrides, train_mixture_policy

    try:
        parse_ratio(a.ratio)
        cfg = load_config(a.config or config_path_from_env())
    except (ValueError, ConfigError) as exc:
        print(f"finevla train: {exc}", file=sys.stderr)
        return 2
    over = {"steps": a.steps, "batch_size": a.batch_size, "device": a.device,
            "threads": a.threads}
    try:
        res, ts = train_mixture_policy(cfg, a.ratio, a.head, a.preset, seed=a.seed,
                                       policy=policy_overrides(a.camera, a.image_encoder,
                                                               a.image_size),
                                       train={k: v for k, v in over.items() if v},
                                       resume=a.resume, progress=not a.quiet)
    except (FileNotFoundError, ValueError) as exc:
        print(f"finevla train: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({"out": str(res.out_dir), "params": res.params, "steps": res.steps,
                      "train_loss": round(res.train_loss, 5),
                      "val_loss": None if res.val_loss is None else round(res.val_loss, 5),
                      "steps_per_s": round(res.steps_per_s, 2),
                      "samples_per_s": round(res.samples_per_s, 1),
                      "seconds": round(res.seconds, 1), "episodes": len(ts.episodes)}))
    return 0
