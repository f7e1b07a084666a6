"""Secondary, offline text metrics of the captions against the verified step texts.

BLEU and chrF come from ``sacrebleu`` (corpus level), ROUGE-L from ``rouge-score`` (mean
F-measure over captions). CIDEr-D is written here because no maintained package on our
index ships it without Java: corpus-level, n = 1..4, TF-IDF n-gram vectors with document
frequencies over the reference sets, clipped candidate weights, a Gaussian length penalty
(sigma = 6) and the factor 10, as defined by Vedantam et al. (CVPR 2015) and the COCO
caption evaluation code.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

_TOKEN = re.compile(r"[a-z0-9]+(?:['-][a-z0-9]+)*")


def tokens(text: str) -> list[str]:
    return _TOKEN.findall(text.lower())


def ngrams(words: list[str], n_max: int = 4) -> Counter[tuple[str, ...]]:
    return Counter(tuple(words[i:i + n]) for n in range(1, n_max + 1)
                   for i in range(len(words) - n + 1))


@dataclass(frozen=True)
class _Vec:
    weights: list[dict[tuple[str, ...], float]]  # per n
    norms: list[float]
    length: int  # number of bigrams (as in the COCO code)


def _vector(counts: Counter[tuple[str, ...]], df: Counter[tuple[str, ...]], log_n: float,
            n_max: int) -> _Vec:
    w: list[dict[tuple[str, ...], float]] = [{} for _ in range(n_max)]
    norms = [0.0] * n_max
    length = 0
    for g, tf in counts.items():
        n = len(g) - 1
        w[n][g] = tf * (log_n - math.log(max(1.0, df[g])))
        norms[n] += w[n][g] ** 2
        if n == 1:
            length += tf
    return _Vec(w, [math.sqrt(x) for x in norms], length)


def _sim(c: _Vec, r: _Vec, n_max: int, sigma: float) -> list[float]:
    delta = c.length - r.length
    out = []
    for n in range(n_max):
        val = sum(min(v, r.weights[n].get(g, 0.0)) * r.weights[n].get(g, 0.0)
                  for g, v in c.weights[n].items())
        if c.norms[n] != 0 and r.norms[n] != 0:
            val /= c.norms[n] * r.norms[n]
        out.append(val * math.exp(-(delta ** 2) / (2 * sigma ** 2)))
    return out


def cider_d(candidates: Sequence[str], references: Sequence[Sequence[str]], n_max: int = 4,
            sigma: float = 6.0) -> tuple[float, list[float]]:
    """Corpus CIDEr-D and the per-caption scores. ``references[i]`` are caption i's refs."""
    if len(candidates) != len(references):
        raise ValueError(f"{len(candidates)} candidates but {len(references)} reference sets")
    if not candidates:
        return math.nan, []
    ref_counts = [[ngrams(tokens(r), n_max) for r in refs] for refs in references]
    df: Counter[tuple[str, ...]] = Counter()
    for refs in ref_counts:
        df.update({g for rc in refs for g in rc})
    log_n = math.log(float(len(candidates)))
    scores = []
    for cand, refs in zip(candidates, ref_counts, strict=True):
        cv = _vector(ngrams(tokens(cand), n_max), df, log_n, n_max)
        total = [0.0] * n_max
        for rc in refs:
            for n, v in enumerate(_sim(cv, _vector(rc, df, log_n, n_max), n_max, sigma)):
                total[n] += v
        mean_n = sum(total) / n_max
        scores.append(10.0 * mean_n / max(1, len(refs)))
    return sum(scores) / len(scores), scores


def text_metrics(candidates: Sequence[str], references: Sequence[str]) -> dict[str, float]:
    """BLEU, chrF (0-100, sacrebleu), ROUGE-L F (0-1) and CIDEr-D of one reference each."""
    import sacrebleu
    from rouge_score import rouge_scorer

    if not candidates:
        return {"bleu": math.nan, "chrf": math.nan, "rouge_l": math.nan, "cider_d": math.nan}
    bleu = sacrebleu.corpus_bleu(list(candidates), [list(references)]).score
    chrf = sacrebleu.corpus_chrf(list(candidates), [list(references)]).score
    scorer = rouge_scorer.RougeScorer(["rougeL"], use_stemmer=False)
    rouge = sum(scorer.score(r, c)["rougeL"].fmeasure
                for c, r in zip(candidates, references, strict=True)) / len(candidates)
    cider, _ = cider_d(candidates, [[r] for r in references])
    return {"bleu": round(bleu, 4), "chrf": round(chrf, 4), "rouge_l": round(rouge, 4),
            "cider_d": round(cider, 4)}
