"""The bundled config/gains.yaml is the default design, verified."""

from __future__ import annotations

import numpy as np

from microrobot_control.certificates import summarize, verify_gains
from microrobot_control.config import CONFIG_DIR
from microrobot_control.gains import read_gains


def test_bundled_gains_verify():
    groups = summarize(verify_gains(read_gains(CONFIG_DIR / "gains.yaml")))
    assert groups == {"observer": True, "controller": True, "loop": True}


def test_bundled_gains_are_the_default_design(default_gains):
    bundled = read_gains(CONFIG_DIR / "gains.yaml")
    np.testing.assert_allclose(bundled.K, default_gains.K, rtol=1e-5)
    np.testing.assert_allclose(bundled.L, default_gains.L, rtol=1e-5)
    assert bundled.u_max == default_gains.u_max
    assert bundled.feed_gravity == default_gains.feed_gravity
