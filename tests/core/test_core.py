"""rrbench.core: the statuses, their groupings and the plain values the tables hold.

That importing it (and rrbench.run.config) loads no numpy is checked in tests/system/test_layout.py.
"""

from __future__ import annotations

import io
import json

import pandas as pd
import pytest

from rrbench.core import FAILED, LEVELS, STOPPED, Status


@pytest.mark.parametrize("status", list(Status))
def test_a_status_is_written_as_its_plain_value(status):
    value = status.value
    assert status == value and hash(status) == hash(value)
    assert str(status) == f"{status}" == value and f"{status:>12}" == f"{value:>12}"
    assert json.dumps({"status": status}) == json.dumps({"status": value})
    buffer = io.BytesIO()
    pd.DataFrame({"status": [status, value]}).to_parquet(buffer)
    back = pd.read_parquet(io.BytesIO(buffer.getvalue()))["status"].tolist()
    assert back == [value, value] and all(type(v) is str for v in back)


def test_the_groupings_partition_the_statuses():
    assert [s.value for s in Status] == [
        "ok",
        "unconverged",
        "infeasible",
        "error",
        "diverged",
        "invalid",
        "timeout",
    ]
    ran_to_the_end = {Status.OK, Status.UNCONVERGED, Status.INFEASIBLE}
    assert set(STOPPED) == set(Status) - ran_to_the_end
    # a failure of the plugin or the run stops the scenario; a divergence is a result
    assert set(FAILED) == set(STOPPED) - {Status.DIVERGED}
    assert pd.Series(["ok", "timeout", "diverged"]).isin(FAILED).tolist() == [False, True, False]
    assert LEVELS == ("position", "velocity", "acceleration")
