"""The drive study (sbw_eval.studies.drive): one named driver, one env, one summary."""

import pytest

from sbw_eval.studies.drive import drive


@pytest.mark.slow
def test_drive_lengthens_the_own_road_to_the_requested_duration():
    d = drive("sbw/Road-v0", "model-based", "dry", 80.0, 120.0, 0)  # 2.7 km, the road is 1.6
    assert d["end_reason"] == "duration" and d["duration_s"] == pytest.approx(120.0)
    assert d["requested_duration_s"] == 120.0 and not d["left_road"]
