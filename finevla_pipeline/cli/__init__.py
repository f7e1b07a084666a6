"""The ``finevla`` command. Each area owns its subcommands in its own module's ``main``."""

from __future__ import annotations

import importlib
import sys

# subcommand -> (module with ``main(argv) -> int``, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "config": ("finevla_pipeline.cli.config", "validate and show the pipeline config"),
    "run": ("finevla_pipeline.cli.run", "materialize a partition (full log kept, failing line last)"),
    "sources": ("finevla_pipeline.sources.inspect", "inspect a dataset, ROS 2 bag or HDF5 file"),
    "sim": ("finevla_policy.sim.cli", "generate and render ManiSkill steerability demos"),
    "review": ("finevla_pipeline.review.cli", "reviewer accounts and the review web app"),
    "annotate": ("finevla_pipeline.annotate.cli", "draft fine-grained annotations"),
    "bench": ("finevla_pipeline.bench.cli", "RoboFine-Bench: build items, predict, score"),
    "mixtures": ("finevla_pipeline.mixtures.cli",
                 "FG:Raw training mixtures: build, show, export (LeRobot v3.0)"),
    "train": ("finevla_pipeline.cli.train", "train a steerable policy on a training mixture"),
    "report": ("finevla_pipeline.report.cli", "build the pipeline report, serve it on 127.0.0.1"),
}


def _usage() -> str:
    lines = ["usage: finevla <command> [args...]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    from finevla_pipeline.instance import ensure_dagster_home

    ensure_dagster_home()  # a missing $DAGSTER_HOME gets the project's dagster.yaml
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    cmd, rest = args[0], args[1:]
    if cmd not in COMMANDS:
        print(f"finevla: unknown command {cmd!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[cmd][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
