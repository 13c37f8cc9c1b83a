"""`run_trial`: the estimators beside the bench give exactly what recording then replaying gives."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.estimator import METHODS
from dcl_hil.experiment import pipeline
from dcl_hil.experiment.evaluate import evaluate
from dcl_hil.experiment.pipeline import run_trial
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario

SCENARIO = load_scenario("paper-experiment")
LINK = LinkConfig.from_scenario(SCENARIO.link)


@pytest.fixture(scope="module")
def reference(paper_trial0):
    _, record = paper_trial0  # of load_scenario("paper-experiment"), like SCENARIO
    return evaluate(record, METHODS, LINK, link_seed=1)


def assert_same(result, reference) -> None:
    np.testing.assert_array_equal(result.eval_times, reference.eval_times)
    assert [repr(e) for e in result.record.events] == [repr(e) for e in reference.record.events]
    for ours, theirs in zip(result.record.events, reference.record.events, strict=True):
        assert type(ours) is type(theirs)
        for name in ("t", "range", "bearing", "v", "w", "R"):
            if hasattr(theirs, name):
                np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name))
    assert result.record.counts == reference.record.counts
    assert result.record.wire_bytes == reference.record.wire_bytes
    for rid, rows in reference.record.truth.items():
        np.testing.assert_array_equal(result.record.truth[rid], rows)
    for rid, scans in reference.record.scans.items():
        assert [s.stamp for s in result.record.scans[rid]] == [s.stamp for s in scans]
    assert set(result.runs) == set(reference.runs) == set(METHODS)
    for name, run in reference.runs.items():
        other = result.runs[name]
        assert other.accounting == run.accounting, name
        assert other.comm == run.comm, name
        assert other.link == run.link, name
        for rid, (x, P) in run.estimates.items():
            np.testing.assert_array_equal(other.estimates[rid][0], x, err_msg=name)
            np.testing.assert_array_equal(other.estimates[rid][1], P, err_msg=name)


@pytest.mark.parametrize("parallel", [True, False], ids=["worker", "in-process"])
def test_run_trial_equals_record_then_evaluate(reference, parallel):
    result = run_trial(SCENARIO, 0, METHODS, LINK, seed=1, link_seed=1, parallel=parallel)
    assert_same(result, reference)
    assert len(result.record.events) > 500  # the trial really produced detections and odometry


def test_an_event_arriving_after_the_release_horizon_fails_loudly(monkeypatch):
    monkeypatch.setattr(pipeline, "RELEASE_HORIZON", 0.0)  # detections are always later than this
    with pytest.raises(RuntimeError, match="RELEASE_HORIZON"):
        run_trial(SCENARIO, 0, ["DR"], LINK, seed=1, parallel=True)


def test_a_failing_worker_reports_its_traceback_without_hanging():
    with pytest.raises(RuntimeError, match="estimator worker failed"):
        run_trial(SCENARIO, 0, ["NO-SUCH-METHOD"], LINK, seed=1, parallel=True)
