"""The sim oracle reviewer (reviewer ``sim-oracle``), for ``format: maniskill`` sources only.

The simulator knows what happened in each episode: ``ground_truth.parquet`` (read by
:func:`finevla_policy.sim.recording.load_ground_truth`) holds per episode its step records
``{name, arm, start, end (frames, end exclusive), facts}`` whose ``facts`` follow the ten
dimensions of SPEC §5, plus the episode's ``objects``, ``scene`` and ``fps``.

The oracle judges a draft step by step against those facts, never by matching words against
the one-sentence ``fg_instruction``. The package, in the order a draft goes through it:

* :mod:`.truth`: the typed ground truth (:class:`Truth`, :class:`GTStep`);
* :mod:`.draft`: draft steps (text, slots, frame span);
* :mod:`.alignment`: each draft step aligned to the GT steps it covers (by time, else by
  order), each GT step owned by one draft step;
* :mod:`.checks`: one check per dimension of SPEC §7 (actor, objects, contact, motion,
  state, hallucinated events, order, omissions), with the tolerances of :class:`Tolerances`;
* :mod:`.text`: the words a policy is trained on: every factor word of a step's text is
  checked against the GT (a contradicted minor axis is still wrong), and text that
  disagrees with its own slots fails;
* :mod:`.judge`: runs the checks, gives the verdicts;
* :mod:`.correction`: keeps right steps' wording, rewrites wrong ones from the GT facts,
  drops hallucinated steps, inserts missing events;
* :mod:`.review`: the reviewer in the store (refuses any source that is not simulated).
"""

from finevla_pipeline.review.oracle.alignment import Aligned, align, compatible
from finevla_pipeline.review.oracle.common import (
    ORACLE,
    ORACLE_VERSION,
    TOL,
    OracleError,
    Tolerances,
)
from finevla_pipeline.review.oracle.correction import (
    Correction,
    correct,
    render_gt_slots,
    render_gt_step,
)
from finevla_pipeline.review.oracle.draft import DStep, draft_steps
from finevla_pipeline.review.oracle.findings import Finding, Judgement
from finevla_pipeline.review.oracle.judge import judge
from finevla_pipeline.review.oracle.review import (
    OracleReport,
    reopen_stale,
    review_draft,
    review_source,
)
from finevla_pipeline.review.oracle.truth import (
    GROUND_TRUTH_FILE,
    GroundTruth,
    GTStep,
    Truth,
    truth_from_row,
    truth_of,
)

__all__ = ["GROUND_TRUTH_FILE", "ORACLE", "ORACLE_VERSION", "TOL", "Aligned", "Correction", "DStep", "Finding",
           "GTStep", "GroundTruth", "Judgement", "OracleError", "OracleReport", "Tolerances",
           "Truth", "align", "compatible", "correct", "draft_steps", "judge",
           "render_gt_slots", "render_gt_step", "reopen_stale", "review_draft", "review_source",
           "truth_from_row", "truth_of"]
