"""Text metrics: corpus CIDEr-D against a hand-computed case; sacrebleu / rouge-score."""

from __future__ import annotations

import math

import pytest

from finevla_pipeline.bench.textmetrics import cider_d, ngrams, text_metrics, tokens


def test_cider_d_hand_computed_case():
    # Two captions, one reference each. Document frequencies over the references:
    # "a" in both (idf log2 - log2 = 0); every other n-gram in one (weight log 2); n-grams
    # absent from the references have df 0 -> log(max(1, 0)) = 0, weight log 2.
    # Caption 1 "a b d" vs "a b c":
    #   unigrams: cand {a:0, b:L, d:L}, ref {a:0, b:L, c:L}: min(b)*b / (sqrt2 L * sqrt2 L) = 1/2
    #   bigrams: cand {ab, bd}, ref {ab, bc}, all weight L: L^2 / (2 L^2) = 1/2
    #   trigrams: abd vs abc: 0; 4-grams: none: 0
    #   both have 2 bigrams: no length penalty -> 10 * (1/2 + 1/2 + 0 + 0) / 4 = 2.5
    # Caption 2 "z" vs "a x y": nothing shared -> 0. Corpus: (2.5 + 0) / 2 = 1.25
    corpus, per = cider_d(["a b d", "z"], [["a b c"], ["a x y"]])
    assert per == pytest.approx([2.5, 0.0])
    assert corpus == pytest.approx(1.25)


def test_cider_d_length_penalty_and_identity():
    # identical 5-word captions in a two-image corpus where no n-gram is shared across
    # images: every n has cosine 1 -> 10
    _corpus, per = cider_d(["p q r s t", "u v w x y"], [["p q r s t"], ["u v w x y"]])
    assert per == pytest.approx([10.0, 10.0])
    # one extra word: 5 vs 4 bigrams, Gaussian penalty exp(-1 / 72) on every n
    _, per = cider_d(["p q r s t k", "u v w x y"], [["p q r s t"], ["u v w x y"]])
    assert per[0] < 10.0 * math.exp(-1 / 72) + 1e-9
    with pytest.raises(ValueError, match="2 candidates but 1 reference sets"):
        cider_d(["a", "b"], [["a"]])


def test_tokens_and_ngrams():
    assert tokens("The left-arm's grip, 90°!") == ["the", "left-arm's", "grip", "90"]
    assert ngrams(["a", "b", "a"], 2) == {("a",): 2, ("b",): 1, ("a", "b"): 1, ("b", "a"): 1}


def test_text_metrics_from_the_libraries():
    refs = ["the right arm lifts the red cube", "the gripper opens above the green zone"]
    same = text_metrics(refs, refs)
    assert same["bleu"] == pytest.approx(100.0) and same["chrf"] == pytest.approx(100.0)
    assert same["rouge_l"] == pytest.approx(1.0)
    worse = text_metrics(["the left arm pushes a blue block", "nothing happens"], refs)
    assert all(worse[k] < same[k] for k in same)
