"""Report figures as PNG data URIs (matplotlib, Agg): embedded, so the page needs no network."""

from __future__ import annotations

import base64
import io
from typing import Any

import numpy as np

from finevla_pipeline.mixtures.ratios import RATIO_KEYS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def data_uri(png: bytes, mime: str = "image/png") -> str:
    return f"data:{mime};base64," + base64.b64encode(png).decode("ascii")


def _fig_uri(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    _plt().close(fig)
    return data_uri(buf.getvalue())


def words_figure(data: list[dict[str, Any]]) -> str | None:
    """Mean words per instruction, raw vs FG, per source."""
    rows = [d for d in data if d.get("raw_words_mean") is not None
            and d.get("fg_words_mean") is not None]
    if not rows:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 2.6))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["raw_words_mean"] for r in rows], 0.4, label="raw")
    ax.bar(x + 0.2, [r["fg_words_mean"] for r in rows], 0.4, label="fine-grained")
    ax.set_xticks(x, [r["source"] for r in rows])
    ax.set_ylabel("words per instruction")
    ax.legend()
    fig.tight_layout()
    return _fig_uri(fig)


def dtw_figure(block: dict[str, Any]) -> str:
    """The dedupe stage's own figure: DTW matrix ordered by cluster + MDS embedding."""
    from finevla_pipeline.dedupe.plots import cluster_figure

    png = cluster_figure(np.asarray(block["distances"], dtype=np.float64),
                         np.asarray(block["clusters"]), np.asarray(block["representative"]),
                         f"{block['source']}: {block['task']}")
    return data_uri(png)


def _curve_points(evals: list[dict[str, Any]], head: str, mode: str, what: str):
    xs, ys, lo, hi = [], [], [], []
    for e in evals:
        if e["head"] != head:
            continue
        g = next((g for g in e["summary"]["groups"]
                  if g["mode"] == mode and g["guidance"] == 1.0), None)
        if g is None:
            continue
        if what == "S":
            y, a, b = g["S_mean"], g.get("S_mean_lo", np.nan), g.get("S_mean_hi", np.nan)
        elif what == "S_decided":
            ci = g.get("S_decided_mean_ci") or {}
            if ci.get("mean") is None:
                continue  # undefined (no pair decided) or a summary from before it existed
            y, a, b = ci["mean"], ci["lo"], ci["hi"]
        else:
            r = g["id"]["success"]
            y, a, b = r["rate"], r["lo"], r["hi"]
        xs.append(RATIO_KEYS.index(e["ratio"]))
        ys.append(y)
        lo.append(y - a)
        hi.append(b - y)
    return xs, ys, [lo, hi]


CURVE_SERIES = (("fg", "success", "success, FG instruction", {"marker": "o"}),
                ("raw", "success", "success, raw instruction", {"marker": "o"}),
                ("fg", "S", "S, every trial (FG)", {"marker": "o"}),
                ("fg", "S_decided", "S among decided trials (FG)",
                 {"marker": "s", "ls": "--", "dx": 0.12}))


def curve_series(evals: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The curve plot's series per head (those with at least one point): label, x (ratio
    index), y and the [below, above] error bar lengths."""
    out = []
    for head in sorted({e["head"] for e in evals}):
        for mode, what, label, style in CURVE_SERIES:
            xs, ys, err = _curve_points(evals, head, mode, what)
            if xs:
                out.append({"head": head, "what": what, "mode": mode, "label": label,
                            "style": style, "x": xs, "y": ys, "err": err})
    return out


def seed_points(evals: list[dict[str, Any]], head: str) -> tuple[list[int], list[float]]:
    """FG-instruction success of every training run of ``head``'s checkpoints that have
    several trainer seeds (the report's training-run table): (ratio index, rate) pairs."""
    from finevla_pipeline.report.findings import seed_table

    pts = [(RATIO_KEYS.index(row["ratio"]), c["success"])
           for row in seed_table(evals) if row["head"] == head for c in row["runs"]]
    return [x for x, _ in pts], [y for _, y in pts]


def curve_figure(evals: list[dict[str, Any]]) -> str | None:
    """Success (FG and raw instruction), steerability S and S among decided trials (offset
    a little to the right, dashed) against the FG:Raw ratio, each with its 95% interval (of
    the primary training run); crosses, a little to the left: the FG success of each
    trainer seed where a checkpoint has several."""
    heads = sorted({e["head"] for e in evals})
    if not heads:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(heads), figsize=(max(7.0, 4.6 * len(heads)), 3.6),
                             squeeze=False)
    series = curve_series(evals)
    for ax, head in zip(axes[0], heads):
        for c in (c for c in series if c["head"] == head):
            st = dict(c["style"])  # the series table stays as it is for the next head
            ax.errorbar(np.asarray(c["x"]) + st.pop("dx", 0.0), c["y"],
                        yerr=np.clip(np.nan_to_num(c["err"]), 0, None), capsize=3,
                        label=c["label"], **st)  # a percentile interval may sit off its point
        sx, sy = seed_points(evals, head)
        if sx:
            ax.scatter(np.asarray(sx) - 0.12, sy, marker="x", s=18, color="0.35", zorder=3,
                       label="success, FG instruction, each trainer seed")
        ax.set_xticks(range(len(RATIO_KEYS)), RATIO_KEYS, fontsize=8)
        ax.set_ylim(-1.05, 1.05)
        ax.axhline(0, color="grey", lw=0.5)
        ax.set_title(f"head: {head}", fontsize=10)
        ax.set_xlabel("FG:Raw")
    legend = {}  # every label once, from whichever panel has it
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(lab, h)
    ncols = 4 if len(heads) > 1 else 2  # one panel is narrower: fewer columns, more rows
    rows = -(-len(legend) // ncols)
    fig.legend(list(legend.values()), list(legend), fontsize=7, loc="lower center",
               ncols=ncols)  # below, off the data
    fig.tight_layout(rect=(0, 0.045 * rows + 0.015, 1, 1))
    return _fig_uri(fig)


def bench_figure(rows: list[dict[str, Any]]) -> str | None:
    """VQA strict accuracy per model and dimension (the benchmark's main table)."""
    vqa = [r for r in rows if r.get("track") == "vqa" and r.get("extraction") == "strict"]
    if not vqa:
        return None
    models = sorted({r["model"] for r in vqa})
    metrics = sorted({r["metric"] for r in vqa})
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3))
    w = 0.8 / len(models)
    for i, m in enumerate(models):
        vals = {r["metric"]: r["value"] for r in vqa if r["model"] == m}
        ax.bar(np.arange(len(metrics)) + i * w, [vals.get(k, np.nan) for k in metrics], w,
               label=m)
    ax.set_xticks(np.arange(len(metrics)) + 0.4 - w / 2, metrics, rotation=35, ha="right",
                  fontsize=7)
    ax.set_ylabel("VQA accuracy (strict)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _fig_uri(fig)
