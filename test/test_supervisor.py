"""The supervisor's gates and latch (microrobot_control.live.supervisor), on stamps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from microrobot_control.live.supervisor import Supervisor, SupervisorError, SupervisorLimits

MS = 1_000_000  # ns
NOISE = 5e-6
SPEED = 0.19  # [m/s], about the bundled robot's terminal speed under u_max and gravity


def make(**kw) -> Supervisor:
    return Supervisor(SupervisorLimits(noise_std=NOISE, max_speed=SPEED, **kw))


def noisy_frames(n, *, period_ms=10, start=None, seed=1):
    start = np.zeros(3) if start is None else start
    rng = np.random.default_rng(seed)
    for k in range(n):
        yield (k + 1) * period_ms * MS, start + rng.normal(0.0, NOISE, 3)


def test_noisy_frames_of_a_robot_at_rest_pass_every_gate():
    sup = make()
    for stamp, y in noisy_frames(2000):
        assert sup.admit(stamp, y)
        assert sup.check(stamp, y, y + 1e-6, np.zeros(3))
        assert sup.timely(stamp, 0.005)
    assert sup.ok and sup.counts["dropped_implausible"] == 0


def test_the_plausible_step_is_the_noise_plus_the_distance_the_robot_can_travel():
    lim = SupervisorLimits(noise_std=NOISE, max_speed=SPEED, n_sigma=8.0)
    assert lim.plausible_step(0.01) == pytest.approx(8 * math.sqrt(2) * NOISE + SPEED * 0.01)


def test_a_10_mm_jump_is_dropped_then_latched_within_the_gate_time():
    sup = make(gate_time=0.03)
    frames = list(noisy_frames(50))
    for stamp, y in frames[:20]:
        assert sup.admit(stamp, y)
    latched_at = None
    for stamp, y in frames[20:50]:
        admitted = sup.admit(stamp, y + np.array([0.01, 0.0, 0.0]))
        assert not admitted  # never used: dropped, then latched
        if not sup.ok and latched_at is None:
            latched_at = stamp
    assert sup.latched.cause == "implausible measurements"
    assert latched_at - frames[20][0] <= 30 * MS
    assert sup.counts["dropped_implausible"] >= 3


def test_one_outlier_is_dropped_and_nothing_latches():
    sup = make()
    frames = list(noisy_frames(30))
    for k, (stamp, y) in enumerate(frames):
        outlier = k == 15
        assert sup.admit(stamp, y + (0.01 if outlier else 0.0)) is not outlier
    assert sup.ok and sup.counts["dropped_implausible"] == 1


def test_a_frame_from_the_future_is_dropped_and_the_real_ones_still_pass():
    sup = make(future_tolerance=0.05)
    now = 1_000 * MS
    assert sup.admit(now, np.zeros(3), now=now)
    assert not sup.admit(now + 1_000 * MS, np.zeros(3), now=now + 10 * MS)  # stamped +1 s
    for k in range(1, 10):
        assert sup.admit(now + k * 10 * MS, np.full(3, 1e-6 * k), now=now + k * 10 * MS + MS)
    assert sup.ok and sup.counts["dropped_future"] == 1


def test_a_frozen_camera_latches():
    sup = make(frozen_frames=5)
    y = np.array([1e-3, 2e-3, 3e-3])
    results = [sup.admit((k + 1) * 10 * MS, y.copy()) for k in range(10)]
    assert results[:5] == [True] * 5 and not any(results[5:])
    assert sup.latched.cause == "frozen camera"


def test_non_finite_inputs_latch_at_once():
    sup = make()
    assert not sup.admit(10 * MS, np.array([0.0, np.nan, 0.0]))
    assert sup.latched.cause == "non-finite measurement"
    sup.reset()
    assert sup.admit(20 * MS, np.zeros(3))
    assert not sup.check(20 * MS, np.zeros(3), np.array([np.inf, 0, 0]), np.zeros(3))
    assert sup.latched.cause == "non-finite estimate"


def test_runaway_latches_after_its_time_and_not_before():
    sup = make(runaway_error=5e-3, runaway_time=0.2)
    far = np.array([0.0, 0.0, 6e-3])
    for k in range(21):  # 0 to 200 ms beyond the bound
        stamp = (k + 1) * 10 * MS
        ok = sup.check(stamp, np.zeros(3), np.zeros(3), far)
        assert ok == (k < 20)
    assert sup.latched.cause == "runaway"


def test_a_short_excursion_beyond_the_runaway_bound_does_not_latch():
    sup = make(runaway_error=5e-3, runaway_time=0.2)
    for k in range(100):
        far = np.array([0.0, 0.0, 6e-3 if k % 10 < 5 else 0.0])  # 50 ms out, 50 ms in
        assert sup.check((k + 1) * 10 * MS, np.zeros(3), np.zeros(3), far)


def test_estimate_off_the_measurement_for_long_latches_while_converging_does_not():
    sup = make(estimate_bound=1e-3, runaway_time=0.2)
    y = np.zeros(3)
    for k in range(10):  # an observer started 2 mm away converging in 100 ms
        p_hat = np.array([0.0, 0.0, 2e-3 * (1 - k / 10)])
        assert sup.check((k + 1) * 10 * MS, y, p_hat, y)
    for k in range(10, 40):
        sup.check((k + 1) * 10 * MS, y, np.array([0.0, 0.0, 2e-3]), y)
    assert sup.latched.cause == "estimate off the measurement"


def test_workspace_and_lumen():
    box = (np.zeros(3), np.full(3, 1e-2))
    sup = make(workspace=box)
    assert sup.check(10 * MS, np.full(3, 5e-3), np.full(3, 5e-3), np.full(3, 5e-3))
    assert not sup.check(20 * MS, np.full(3, 5e-3), np.array([5e-3, 5e-3, 2e-2]), np.zeros(3))
    assert sup.latched.cause == "estimate outside the workspace"

    # a lumen: the ball of radius 1 mm around the origin
    sup = make(
        lumen=lambda p: float(np.linalg.norm(p)) - 1e-3, lumen_tolerance=4e-5, gate_time=0.03
    )
    outside = np.array([1.2e-3, 0.0, 0.0])
    assert sup.admit(10 * MS, outside * 0.5)
    verdicts = []
    for k in range(2, 8):
        # the robot "walks" out slowly enough to pass the plausibility gate
        verdicts.append(sup.admit(k * 10 * MS, outside + 1e-6 * k))
    assert not sup.ok and sup.latched.cause == "measured outside the lumen"
    assert verdicts[0] and not verdicts[-1]


def test_latency_single_late_frames_are_refused_a_run_of_them_latches():
    sup = make(latency_limit=0.02, late_time=0.1)
    for k in range(30):  # a warm-up: late from the start, never on time yet: refused only
        assert not sup.timely((k + 1) * MS, 0.3)
    assert sup.ok
    for k in range(100):
        late = k % 20 == 0
        assert sup.timely((k + 1) * 10 * MS, 0.025 if late else 0.01) is not late
    assert sup.ok
    for k in range(100, 112):
        sup.timely((k + 1) * 10 * MS, 0.03)
    assert sup.latched.cause == "latency beyond the certified delay"


def test_the_latch_holds_until_reset_and_reset_starts_the_gates_afresh():
    sup = make(frozen_frames=3)
    y = np.full(3, 1e-3)
    for k in range(5):
        sup.admit((k + 1) * 10 * MS, y)
    first = sup.latched
    assert first is not None
    # anything after the latch is refused, and the first cause is kept
    assert not sup.admit(100 * MS, y + 1e-6)
    assert not sup.check(100 * MS, y, y, y)
    assert sup.latch("another", "", 110 * MS) == first
    assert sup.reset() == first and sup.ok
    assert sup.admit(120 * MS, y)  # the frozen count restarted
    assert sup.counts["faults"] == 1 and sup.counts["resets"] == 1


@pytest.mark.parametrize(
    "bad",
    [
        {"noise_std": -1.0},
        {"max_speed": math.nan},
        {"gate_time": -0.1},
        {"frozen_frames": -1},
        {"workspace": (np.ones(3), np.zeros(3))},
    ],
)
def test_nonsense_limits_are_an_error(bad):
    kw = {"noise_std": NOISE, "max_speed": SPEED, **bad}
    with pytest.raises(SupervisorError):
        SupervisorLimits(**kw)
