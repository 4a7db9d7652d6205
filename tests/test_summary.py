"""Exact tests of the paper's run summary figures."""

import pytest

from tacex_dsrl.summary import final_return, normalized_auc


def test_constant_curve():
    assert final_return([0, 50, 100], [0.4, 0.4, 0.4], 100) == pytest.approx(0.4)
    assert normalized_auc([0, 50, 100], [0.4, 0.4, 0.4], 100) == pytest.approx(0.4)


def test_linear_ramp_by_hand():
    # success rises linearly from 0 at step 0 to 1 at step 100
    assert normalized_auc([0, 100], [0.0, 1.0], 100) == pytest.approx(0.5)
    # mean of the ramp over [90, 100] is 0.95
    assert final_return([0, 100], [0.0, 1.0], 100) == pytest.approx(0.95)


def test_step_change_inside_the_final_window_is_time_weighted():
    # 0 until step 94, then linear to 1 at step 96, then 1
    steps, rates = [0, 94, 96, 100], [0.0, 0.0, 1.0, 1.0]
    assert final_return(steps, rates, 100) == pytest.approx((1.0 + 4.0) / 10)
    assert normalized_auc(steps, rates, 100) == pytest.approx(5.0 / 100)


def test_unsorted_points_and_errors():
    assert normalized_auc([100, 0], [1.0, 0.0], 100) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        final_return([], [], 100)
