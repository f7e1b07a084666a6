"""DTW distance-matrix throughput: ours vs dtaidistance and tslearn, same run, same cores.

Standard workload (issue 3): N=150 sequences, lengths 150-250, 8-dim EEF frames (position
3 + unit quaternion xyzw 4 + gripper 1, smooth random walks). Cells = Σ over pairs T_i·T_j.

    .venv/bin/python benchmarks/bench_dtw.py [--threads 2] [--repeat 3] [--n 150] [--json out]

Prints Mcell/s per implementation and the ratios against dtaidistance-Euclidean, for our
default fast path (``FrameCost.sqrt="fast"``) and the bit-exact path (``sqrt="ieee"``);
checks that our fast Euclidean variant equals dtaidistance's distances to 1e-9 relative,
and reports the fast path's accuracy against the bit-exact path and the polynomial arccos
against libm's on the same workload. This is a benchmark, not a timed test: on a shared
machine compare the ratios of one run.

``--ab [REV] [--case twice|const-half|const]`` (issue 14) times, in the same process and interleaved rounds, the fast full
quaternion cost of this tree against the kernel at git revision REV (default ``8c0251b^``,
the last dot-form kernel before the exact-zero rotation term; its single-module
``finevla_pipeline/dedupe/dtw.py`` is imported from ``git show`` under another name), plus
this tree's kernel with the earlier rotation-term forms (``rotation="chord"``, the first
exact-zero version; ``"legacy"``, the old instruction sequence on today's gather), on one
thread (CPU time of the thread, robust to other processes' load) and on ``--threads``
(wall time), and checks the values agree. ``--case`` swaps in a workload where near-zero
rotations are common (duplicates, held orientations: ``case_workload``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def workload(n: int, seed: int = 0, lo: int = 150, hi: int = 250) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        T = int(rng.integers(lo, hi + 1))
        p = np.cumsum(rng.normal(0, 0.01, (T, 3)), axis=0)
        q = np.cumsum(rng.normal(0, 0.02, (T, 4)), axis=0) + np.array([0, 0, 0, 1.0])
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
        g = (np.arange(T) > rng.integers(T // 4, 3 * T // 4)).astype(float)[:, None]
        out.append(np.ascontiguousarray(np.hstack([p, q, g])))
    return out


CASES = ("standard", "twice", "const-half", "const")
HELD_QUAT = np.array([0.1, 0.7, 0.1, 0.7]) / np.linalg.norm([0.1, 0.7, 0.1, 0.7])


def case_workload(case: str, n: int) -> list[np.ndarray]:
    """The standard workload, or a case where near-zero rotations are common: ``twice`` (the
    first n/2 sequences, each present twice: duplicates), ``const-half`` / ``const`` (half /
    all of the sequences hold one quaternion in every frame: every cell between two of them
    is a zero rotation)."""
    seqs = workload(n)
    if case == "twice":
        seqs = seqs[:n // 2] + [s.copy() for s in seqs[:n - n // 2]]
    elif case in ("const-half", "const"):
        for s in seqs[:n if case == "const" else n // 2]:
            s[:, 3:7] = HELD_QUAT
    elif case != "standard":
        raise ValueError(f"--case must be one of {CASES}, got {case!r}")
    return seqs


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, res = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return best, res


def best_of_rounds(fns: dict, rounds: int) -> tuple[dict[str, float], dict[str, object]]:
    best = {k: float("inf") for k in fns}
    res: dict[str, object] = {}
    for _ in range(rounds):
        for k, fn in fns.items():
            t, res[k] = best_of(fn, 1)
            best[k] = min(best[k], t)
    return best, res


OLD_REV = "8c0251b^"
OLD_PATH = "finevla_pipeline/dedupe/dtw.py"


def load_old_dtw(rev: str, workdir: str):
    """The single-module DTW kernel of git revision ``rev``, importable next to today's:
    its generated kernels import from it under the name ``finevla_dtw_old``."""
    import importlib.util
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    src = subprocess.run(["git", "-C", root, "show", f"{rev}:{OLD_PATH}"], check=True,
                         capture_output=True, text=True).stdout
    src = src.replace("from finevla_pipeline.dedupe.dtw import", "from finevla_dtw_old import")
    path = os.path.join(workdir, "finevla_dtw_old.py")
    with open(path, "w") as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location("finevla_dtw_old", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["finevla_dtw_old"] = mod
    spec.loader.exec_module(mod)
    return mod


def thread_best(fns: dict, rounds: int) -> dict[str, float]:
    """Best CPU time of the calling thread per function over interleaved rounds."""
    best = {k: float("inf") for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.thread_time()
            fn()
            best[k] = min(best[k], time.thread_time() - t0)
    return best


def ab(a, seqs: list[np.ndarray]) -> int:
    """Old kernel (git ``a.ab``) vs this tree's, same process: see the module docstring."""
    import tempfile

    from finevla_pipeline.dedupe.dtw import FrameCost, distance_matrix, pair_distances

    with tempfile.TemporaryDirectory(prefix="bench_dtw_ab_") as tmp:
        old = load_old_dtw(a.ab, tmp)
        n = len(seqs)
        pa, pb = np.triu_indices(n, 1)
        cells = int(sum(len(seqs[i]) * len(seqs[j]) for i, j in zip(pa, pb, strict=True)))
        new_c, old_c = FrameCost.eef(), old.FrameCost.eef()

        def variants(threads: int) -> dict:
            return {
                f"old kernel ({a.ab})": lambda: old.distance_matrix(seqs, old_c,
                                                                     threads=threads),
                "new kernel": lambda: distance_matrix(seqs, new_c, threads=threads),
                "new, rotation=chord": lambda: pair_distances(seqs, pa, pb, new_c,
                                                              threads=threads,
                                                              rotation="chord"),
                "new, rotation=legacy": lambda: pair_distances(seqs, pa, pb, new_c,
                                                               threads=threads,
                                                               rotation="legacy"),
            }

        M_old = old.distance_matrix(seqs, old_c, threads=1)
        M_new = distance_matrix(seqs, new_c, threads=1)
        for fn in variants(1).values():
            fn()
        one = thread_best(variants(1), a.repeat)
        from dtaidistance import dtw_ndim

        dtai = {"dtaidistance euclidean": lambda: dtw_ndim.distance_matrix_fast(
            seqs, inner_dist="euclidean", parallel=True)}
        multi, _ = best_of_rounds({**variants(a.threads), **dtai}, a.repeat)
    dt = multi.pop("dtaidistance euclidean")
    base1, basem = one[f"old kernel ({a.ab})"], multi[f"old kernel ({a.ab})"]
    print(f"A/B ({a.case}): N={n}, {cells / 1e6:.1f} Mcells, best of {a.repeat} interleaved rounds; "
          f"load average {os.getloadavg()[0]:.2f} at the end")
    print(f"{'kernel':28s} {'1 thread (CPU s)':>17s} {'vs old':>7s} "
          f"{f'{a.threads} threads (wall s)':>19s} {'vs old':>7s} {'vs dtai':>8s}")
    for k in one:
        print(f"{k:28s} {one[k]:17.4f} {base1 / one[k]:6.3f}x {multi[k]:19.4f} "
              f"{basem / multi[k]:6.3f}x {dt / multi[k]:7.2f}x")
    print(f"{'dtaidistance euclidean':28s} {'':17s} {'':7s} {dt:19.4f}")
    off = np.abs(M_new - M_old)
    print(f"new vs old normalised distances: max abs {off.max():.2e} (old dot form: ~1e-8 "
          f"per frame on duplicates, the new form exactly 0)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"case": a.case, "cells": cells, "one_thread_cpu_s": one, "threads": a.threads,
                       "multi_wall_s": multi, "dtaidistance_wall_s": dt, "max_abs_new_vs_old": float(off.max()),
                       "loadavg": os.getloadavg()[0]}, f, indent=2)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=150)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-tslearn", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--ab", nargs="?", const=OLD_REV, default=None, metavar="REV",
                    help="A/B of the full quaternion cost against the kernel of git REV "
                         f"(default {OLD_REV})")
    ap.add_argument("--case", choices=CASES, default="standard",
                    help="--ab workload: standard, or near-zero rotations common "
                         "(case_workload)")
    a = ap.parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = str(a.threads)  # dtaidistance's OpenMP (read at first use)
    if a.ab:
        return ab(a, case_workload(a.case, a.n))

    from dtaidistance import dtw_ndim

    from finevla_pipeline.dedupe.dtw import LANES, FrameCost, distance_matrix, pair_distances

    seqs = workload(a.n)
    lens = np.asarray([len(s) for s in seqs], np.int64)
    pa, pb = np.triu_indices(a.n, 1)
    cells = int((lens[pa] * lens[pb]).sum())
    quat, euc, libm = FrameCost.eef(), FrameCost.euclidean(8), FrameCost.eef(acos="libm")
    quat_x, euc_x = FrameCost.eef(sqrt="ieee"), FrameCost.euclidean(8, sqrt="ieee")
    for c in (quat, euc, libm, quat_x, euc_x):  # compile (or load the cache) outside timing
        distance_matrix(seqs[:LANES + 2], c, threads=1)

    fns = {
        "finevla quat (full cost)": lambda: distance_matrix(seqs, quat, threads=a.threads),
        "finevla euclidean": lambda: pair_distances(seqs, pa, pb, euc, threads=a.threads),
        "dtaidistance euclidean": lambda: dtw_ndim.distance_matrix_fast(
            seqs, inner_dist="euclidean", parallel=True),
        "finevla quat, bit-exact": lambda: distance_matrix(seqs, quat_x, threads=a.threads),
        "finevla euclidean, bit-exact": lambda: pair_distances(seqs, pa, pb, euc_x,
                                                              threads=a.threads),
    }
    # rounds interleave the implementations, so load from other processes hits all alike
    runs, results = best_of_rounds(fns, a.repeat)
    M_quat, (d_euc, _), R, M_quat_x, (d_euc_x, _) = (results[k] for k in fns)
    if not a.no_tslearn:
        from tslearn.metrics import cdist_dtw
        from tslearn.utils import to_time_series_dataset

        ds = to_time_series_dataset(seqs)
        cdist_dtw(ds[:4], n_jobs=1)
        t, _ = best_of(lambda: cdist_dtw(ds, n_jobs=a.threads), 1)
        runs["tslearn cdist_dtw"] = t

    ref = np.asarray(R)[pa, pb]
    rel = float(np.max(np.abs(d_euc - ref) / np.maximum(ref, 1e-300)))
    assert rel <= 1e-9, f"euclidean variant differs from dtaidistance: max rel {rel:.3g}"
    rel_x = float(np.max(np.abs(d_euc - d_euc_x) / d_euc_x))
    q_abs_x = float(np.max(np.abs(M_quat - M_quat_x)))
    q_rel_x = float(np.max(np.abs(M_quat - M_quat_x)[pa, pb] / M_quat_x[pa, pb]))
    M_libm = distance_matrix(seqs, libm, threads=a.threads)
    acc = float(np.max(np.abs(M_quat - M_libm)))
    rel_acc = float(np.max(np.abs(M_quat - M_libm)[pa, pb] / M_libm[pa, pb]))

    base = runs["dtaidistance euclidean"]
    print(f"workload: N={a.n}, lengths {lens.min()}-{lens.max()}, dim 8, "
          f"{len(pa)} pairs, {cells / 1e6:.1f} Mcells, threads={a.threads}, lanes={LANES}")
    print(f"{'implementation':28s} {'seconds':>8s} {'Mcell/s':>9s} {'vs dtai':>8s}")
    out = {}
    for name, sec in runs.items():
        mc = cells / sec / 1e6
        out[name] = {"seconds": sec, "mcell_per_s": mc, "ratio_vs_dtaidistance": base / sec}
        print(f"{name:28s} {sec:8.3f} {mc:9.1f} {base / sec:7.2f}x")
    print(f"euclidean (fast) vs dtaidistance: max relative difference {rel:.2e} (<= 1e-9)")
    print(f"fast vs bit-exact: euclidean max rel {rel_x:.2e}; quat normalised distances "
          f"max abs {q_abs_x:.2e}, max rel {q_rel_x:.2e}")
    print(f"fast (polynomial arccos) vs libm arccos, normalised distances: max abs {acc:.2e}, "
          f"max rel {rel_acc:.2e}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"cells": cells, "threads": a.threads, "runs": out,
                       "euclid_max_rel_vs_dtai": rel, "euclid_fast_vs_exact_max_rel": rel_x,
                       "quat_fast_vs_exact_max_abs": q_abs_x,
                       "quat_fast_vs_exact_max_rel": q_rel_x, "poly_vs_libm_max_abs": acc,
                       "poly_vs_libm_max_rel": rel_acc}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
