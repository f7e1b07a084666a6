"""Render the collected report data into ``report/index.html`` (self-contained: CSS inline,
every image a data URI, a CSP that forbids any fetch) and ``report/report.json``."""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path
from typing import Any

from finevla_pipeline.report import findings, plots
from finevla_pipeline.storage import write_bytes, write_json

TEMPLATES = Path(__file__).resolve().parent / "templates"
SECTIONS = (("data", "Data"), ("dedupe", "Dedupe"), ("mixtures", "Mixtures"),
            ("steerability", "Steerability"), ("bench", "Benchmark"))
MAX_MEDIA = 8
MAX_GIF_BYTES = 1_500_000


def _media(evals: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rollout GIFs (PNG strips when a GIF is large) of every evaluation, up to MAX_MEDIA."""
    out = []
    for e in evals:
        for m in e["summary"].get("media", []):
            base = Path(e["dir"]) / "media"
            gif, png = base / m["gif"], base / m["png"]
            if gif.is_file() and gif.stat().st_size <= MAX_GIF_BYTES:
                uri = plots.data_uri(gif.read_bytes(), "image/gif")
            elif png.is_file():
                uri = plots.data_uri(png.read_bytes())
            else:
                continue
            out.append({**m, "uri": uri, "checkpoint": f"{e['ratio']} / {e['head']}"})
    return out[:MAX_MEDIA]


def _factor_figs(evals: list[dict[str, Any]]) -> list[dict[str, str]]:
    out = []
    for e in evals:
        p = Path(e["dir"]) / "factors.png"
        if p.is_file():
            out.append({"name": f"{e['ratio']} / {e['head']}",
                        "uri": plots.data_uri(p.read_bytes())})
    return out


def figures(r: dict[str, Any]) -> dict[str, Any]:
    return {"words": plots.words_figure(r["data"]),
            "dtw": [{"task": b["task"], "uri": plots.dtw_figure(b)} for b in r["dedupe"]],
            "curve": plots.curve_figure(r["evaluations"]),
            "factors": _factor_figs(r["evaluations"]), "media": _media(r["evaluations"]),
            "bench": plots.bench_figure(r["bench"] or [])}


def analysis(r: dict[str, Any]) -> dict[str, Any]:
    heads = sorted({e["head"] for e in r["evaluations"]})
    return {"table": findings.steer_table(r["evaluations"]),
            "factor_table": findings.factor_table(r["evaluations"]),
            "seed_table": findings.seed_table(r["evaluations"]),
            "shapes": [s for h in heads if (s := findings.curve_shape(r["evaluations"], h))],
            "targets": [{"head": h, **t} for h in heads
                        for t in findings.targets(r["evaluations"], h)]}


def _clean(x: Any) -> Any:
    """JSON without NaN (null instead), so browsers and strict parsers read it."""
    if isinstance(x, float):
        return None if math.isnan(x) or math.isinf(x) else x
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


def render_html(r: dict[str, Any], an: dict[str, Any], figs: dict[str, Any]) -> str:
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                             autoescape=jinja2.select_autoescape(["html"]),
                             undefined=jinja2.ChainableUndefined)
    values = sorted({v for d in r["data"] for c in (d.get("verdicts") or {}).values() for v in c})
    return env.get_template("index.html").render(
        r=r, figs=figs, sections=SECTIONS, css=(TEMPLATES / "report.css").read_text(),
        verdict_values=values, bench_rows=r["bench"] or [],
        generated=dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), **an)


def write_report(r: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    out = Path(out_dir)
    an = analysis(r)
    html = render_html(r, an, figures(r))
    data = {**r, "dedupe": [{k: v for k, v in b.items() if k != "distances"}
                            for b in r["dedupe"]], **an}
    return {"html": write_bytes(html.encode(), out / "index.html"),
            "json": write_json(_clean(json.loads(json.dumps(data, default=str))),
                               out / "report.json")}
