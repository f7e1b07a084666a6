#!/usr/bin/env python3
"""Start ``dagster dev`` so that Ctrl-C and SIGTERM stop it (and its children) cleanly.

A process started in the background inherits SIGINT as *ignored*, and ``dagster dev``
then never stops on SIGTERM. This wrapper restores the default handlers for the child,
runs it in its own process group and forwards SIGINT/SIGTERM to the whole group, killing
it if it has not exited after a grace period.

    python scripts/serve_ui.py --host 127.0.0.1 --port 3000 [extra dagster dev args]
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

GRACE_S = 20.0


def _restore_defaults() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    os.setpgrp()


def main(argv: list[str]) -> int:
    cmd = [os.path.join(os.path.dirname(sys.executable), "dagster"), "dev",
           "-m", "finevla_pipeline.definitions", *argv]
    child = subprocess.Popen(cmd, preexec_fn=_restore_defaults)  # noqa: PLW1509
    stopping = {"at": None}

    def forward(signum: int, _frame: object) -> None:
        if stopping["at"] is None:
            stopping["at"] = time.monotonic()
            print(f"\n[serve_ui] stopping dagster dev (signal {signum})", file=sys.stderr)
        try:
            os.killpg(child.pid, signal.SIGINT)
        except ProcessLookupError:
            pass

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    while True:
        try:
            return child.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            if stopping["at"] is not None and time.monotonic() - stopping["at"] > GRACE_S:
                try:
                    os.killpg(child.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
