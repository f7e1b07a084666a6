"""``finevla run``: materialize assets of one partition with the ``dagster`` CLI.

Creates a missing ``$DAGSTER_HOME`` (default ``<data_root>/dagster_home``) with the project's
``dagster.yaml``, keeps Dagster's full output in ``<data_root>/logs/run-<partition>-<time>.log``
and prints one line per finished step; a failed run ends with the log's path and, last,
the one line that says what went wrong (the innermost error, not the wrappers around it).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import re
import subprocess
import sys
from pathlib import Path

from finevla_pipeline.config import ConfigError, load_config
from finevla_pipeline.instance import ensure_dagster_home

_ERROR = re.compile(r"^\s*(?:[\w.]+\.)?(\w*(?:Error|Failure|Exception|Exit)): (.+)$")
_WRAPPERS = {"DagsterExecutionStepExecutionError", "DagsterUserCodeProcessError",
             "DagsterExecutionInterruptedError", "DagsterUserCodeExecutionError",
             "DagsterEventLogInvalidForRun", "Error"}
# Dagster's console line: "... - <pid> - <step key> - STEP_SUCCESS - ..."
_STEP = re.compile(r" - (\w+) - (STEP_SUCCESS|STEP_FAILURE) - ")
# the run's own failure event names its failed steps: "Steps failed: ['a', 'b']."
_RUN_FAILED_STEPS = re.compile(r"RUN_FAILURE - .*Steps failed: \[([^\]]*)\]")


def failed_steps(log: str) -> list[str]:
    """Step keys a failed run's RUN_FAILURE event names (empty if it names none)."""
    for m in _RUN_FAILED_STEPS.finditer(log):
        return [k.strip().strip("'\"") for k in m.group(1).split(",") if k.strip()]
    return []


def useful_line(log: str) -> str:
    """The first error line that is not one of Dagster's wrappers (the root cause comes
    first in a chained traceback), else the last non-empty line."""
    for line in log.splitlines():
        m = _ERROR.match(line)
        if m and m.group(1) not in _WRAPPERS:
            return f"{m.group(1)}: {m.group(2).strip()}"
    lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
    return lines[-1] if lines else "(no output)"


def _command(select: str, partition: str) -> list[str]:
    dagster = Path(sys.executable).parent / "dagster"
    return [str(dagster), "asset", "materialize", "-m", "finevla_pipeline.definitions",
            "--select", select, "--partition", partition]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="finevla run")
    ap.add_argument("--partition", required=True, help="a source name of the config")
    ap.add_argument("--select", default="*", help="asset selection (default: all)")
    ap.add_argument("--config", default=None, help="config file (default: $FINEVLA_CONFIG "
                    "or finevla.yaml)")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, strict=False)
    except ConfigError as err:
        print(f"config error:\n{err}")
        return 1
    env = dict(os.environ)
    if args.config:
        env["FINEVLA_CONFIG"] = str(Path(args.config).resolve())
    env["DAGSTER_HOME"] = str(ensure_dagster_home(
        env.get("DAGSTER_HOME") or Path(cfg.root) / "dagster_home"))
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    log = Path(cfg.root) / "logs" / f"run-{args.partition}-{stamp}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as out:
        proc = subprocess.Popen(_command(args.select, args.partition), env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        assert proc.stdout is not None
        failed: set[str] = set()
        for line in proc.stdout:
            out.write(line)
            m = _STEP.search(line)
            if m:
                ok = m.group(2) == "STEP_SUCCESS"
                if not ok:
                    failed.add(m.group(1))
                print(f"{'ok  ' if ok else 'FAIL'} {m.group(1)}", flush=True)
        rc = proc.wait()
    if rc == 0:
        print(f"done: {args.select} for {args.partition}; full log {log}")
        return 0
    text = log.read_text()
    for key in failed_steps(text):  # a step whose own event line was not on the console
        if key not in failed:
            print(f"FAIL {key}")
    print(f"failed (exit {rc}); full log {log}")
    print(useful_line(text))
    return 1
