"""ReferenceBuffer: the controller's reference by stamp, interpolated, held before its start."""

from __future__ import annotations

import numpy as np

from microrobot_control.live.reference_buffer import ReferenceBuffer


def _sample(p: float) -> np.ndarray:
    return np.array([[p, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def test_interpolates_between_stamps_and_holds_the_first_position_at_rest() -> None:
    buf = ReferenceBuffer(keep_ns=10**9)
    assert buf.at(5) is None and buf.newest() is None
    assert buf.add(100, _sample(1.0)) and buf.add(200, _sample(3.0))
    np.testing.assert_allclose(buf.at(150)[0, 0], 2.0)
    before = buf.at(50)
    np.testing.assert_allclose(before[0], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(before[1:], 0.0)  # held at rest, not moving
    assert buf.begins_after(50) and not buf.begins_after(100)
    np.testing.assert_allclose(buf.at(300)[0, 0], 3.0)  # after the newest: the newest


def test_an_older_sample_is_refused_and_the_same_stamp_replaces() -> None:
    buf = ReferenceBuffer(keep_ns=10**9)
    buf.add(100, _sample(1.0))
    buf.add(200, _sample(2.0))
    assert not buf.add(150, _sample(9.0))
    assert buf.add(200, _sample(5.0))
    assert buf.stamps == [100, 200] and buf.at(200)[0, 0] == 5.0


def test_forgetting_keeps_one_sample_before_the_window() -> None:
    buf = ReferenceBuffer(keep_ns=100)
    for k in range(10):
        buf.add(100 * k, _sample(float(k)))
    buf.forget_before(900)
    # 800 is the window's start; the sample before it stays so that 800 still interpolates
    assert buf.stamps[0] == 700 and buf.newest() == 900
    np.testing.assert_allclose(buf.at(850)[0, 0], 8.5)
