"""policy_evaluations fails with a message naming what is missing (no sim needed)."""

from __future__ import annotations

import dagster as dg
import pytest

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.evaluate import eval_source, policy_evaluations
from finevla_pipeline.config import load_config


def _config(tmp_path):
    p = tmp_path / "finevla.yaml"
    p.write_text(f"data_root: {tmp_path / 'data'}\nsources:\n"
                 "  - {name: real, format: lerobot, path: /nonexistent, preset: aloha_14}\n"
                 "  - {name: sim, format: maniskill, preset: maniskill_panda_eef}\n")
    return p


def test_missing_checkpoint_names_the_partition(tmp_path, dagster_home):
    cfg = _config(tmp_path)
    res = dg.materialize([policy_evaluations], partition_key="oft|1:2",
                         resources={"finevla": FineVLAResource(config_path=str(cfg))},
                         instance=dg.DagsterInstance.get(), raise_on_error=False)
    assert not res.success
    err = next(e for e in res.all_events if e.event_type_value == "STEP_FAILURE")
    error = err.event_specific_data.error
    msg = error.message + "".join(c.message for c in [error.cause] if c is not None)
    assert "policies/1:2/oft: no checkpoint" in msg and "partition oft|1:2" in msg


def test_eval_source_picks_the_sim_source_and_rejects_others(tmp_path):
    cfg = load_config(_config(tmp_path))
    assert eval_source(cfg).name == "sim"
    with pytest.raises(ValueError, match="source 'real' is lerobot"):
        eval_source(cfg, "real")
