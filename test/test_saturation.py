"""The actuation stage's force limit: per axis (clip) or direction kept (scale)."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.actuation.saturation import POLICIES, saturate


def test_clip_limits_each_axis_and_scale_keeps_the_direction() -> None:
    u = np.array([0.3, -0.05, 0.1])
    np.testing.assert_allclose(saturate(u, 0.1, "clip"), [0.1, -0.05, 0.1])
    scaled = saturate(u, 0.1, "scale")
    np.testing.assert_allclose(scaled, u * (0.1 / 0.3))
    np.testing.assert_allclose(scaled / np.linalg.norm(scaled), u / np.linalg.norm(u))


@pytest.mark.parametrize("policy", POLICIES)
def test_a_gradient_within_the_limit_passes_unchanged_and_is_not_aliased(policy: str) -> None:
    u = np.array([0.05, -0.1, 0.0])
    out = saturate(u, 0.1, policy)
    np.testing.assert_array_equal(out, u)
    out[0] = 1.0
    assert u[0] == 0.05  # the caller's command is not modified through the result
