"""Each metric of the paper on hand-computed cases."""

import math

import numpy as np
import pytest

from magvla_model.metrics import action_metrics, phase_metrics


def _case():
    # 2 samples, chunk 2, 4 dims
    true = np.zeros((2, 2, 4))
    pred = np.zeros((2, 2, 4))
    true[0, 0] = [10, 0, 0, 0]
    pred[0, 0] = [8, 6, 0, 0]  # err (-2, 6): squared 4 + 36
    true[0, 1] = [0, 10, 0, 0]
    pred[0, 1] = [0, -10, 0, 0]  # err 20 on y_left: squared 400
    true[1, 0] = [0, 0, 6, 8]
    pred[1, 0] = [0, 0, 6, 8]  # exact
    true[1, 1] = [1, 1, 1, 1]  # past the episode end (invalid)
    pred[1, 1] = [100, 100, 100, 100]
    valid = np.array([[True, True], [True, False]])
    phase = np.array([0, 1])
    return pred, true, valid, phase


def test_rmse_overall_phase_and_axis() -> None:
    m = action_metrics(*_case())
    # valid steps: 3 steps x 4 dims = 12 values; squared errors 4 + 36 + 400
    assert m["rmse_overall"] == pytest.approx(math.sqrt(440 / 12))
    assert m["rmse_approach"] == pytest.approx(math.sqrt(440 / 8))  # sample 0: 2 steps x 4 dims
    assert m["rmse_transport"] == pytest.approx(0.0)  # sample 1's only valid step is exact
    assert m["rmse_x_left"] == pytest.approx(math.sqrt(4 / 3))
    assert m["rmse_y_left"] == pytest.approx(math.sqrt((36 + 400) / 3))
    assert m["rmse_x_right"] == 0.0 and m["rmse_y_right"] == 0.0


def test_endpoint_uses_the_last_step_of_full_chunks_only() -> None:
    m = action_metrics(*_case())
    assert m["endpoint_mean"] == pytest.approx(20.0)  # sample 0 last step: ||(0, -20, 0, 0)||; sample 1 excluded
    assert m["endpoint_median"] == pytest.approx(20.0)


def test_direction_accuracy_and_cosine_on_moving_steps() -> None:
    m = action_metrics(*_case())
    # moving steps (||true|| >= 5): (10,0,0,0) vs (8,6,0,0) cos 0.8; (0,10,0,0) cos -1; (0,0,6,8) cos 1
    assert m["moving_steps"] == 3
    assert m["direction_accuracy"] == pytest.approx(2 / 3)
    assert m["mean_cosine"] == pytest.approx((0.8 - 1 + 1) / 3)


def test_small_true_actions_are_not_moving_and_zero_predictions_fail() -> None:
    true = np.array([[[1.0, 0, 0, 0]], [[10.0, 0, 0, 0]]])
    pred = np.array([[[1.0, 0, 0, 0]], [[0.0, 0, 0, 0]]])
    m = action_metrics(pred, true, np.ones((2, 1), bool), np.array([0, 0]))
    assert m["moving_steps"] == 1 and m["direction_accuracy"] == 0.0 and m["mean_cosine"] == 0.0


def test_phase_accuracy() -> None:
    m = phase_metrics(np.array([0, 0, 0, 1, 1]), np.array([0, 1, 0, 1, 0]))
    assert m["phase_accuracy_overall"] == pytest.approx(3 / 5)
    assert m["phase_accuracy_approach"] == pytest.approx(2 / 3)
    assert m["phase_accuracy_transport"] == pytest.approx(1 / 2)


def test_shape_mismatch_is_refused() -> None:
    with pytest.raises(ValueError, match="do not match"):
        action_metrics(np.zeros((2, 5, 4)), np.zeros((2, 4, 4)), np.ones((2, 5), bool), np.zeros(2))
