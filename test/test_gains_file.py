"""The bundled config/gains.yaml is the default design, verified."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.config import CONFIG_DIR
from microrobot_control.control.certificates import summarize, verify_gains
from microrobot_control.control.gains import read_gains


def test_bundled_gains_verify():
    groups = summarize(verify_gains(read_gains(CONFIG_DIR / "gains.yaml")))
    assert groups == {"observer": True, "controller": True, "loop": True, "gaps": True}


def test_bundled_gains_are_the_default_design(default_gains):
    bundled = read_gains(CONFIG_DIR / "gains.yaml")
    np.testing.assert_allclose(bundled.K, default_gains.K, rtol=1e-5)
    np.testing.assert_allclose(bundled.L, default_gains.L, rtol=1e-5)
    assert bundled.u_max == default_gains.u_max
    assert bundled.feed_gravity == default_gains.feed_gravity


def test_delay_margins():
    from microrobot_control.control.certificates import delay_margin, sampled_loop_matrix

    default = read_gains(CONFIG_DIR / "gains.yaml")
    realtime = read_gains(CONFIG_DIR / "gains_realtime.yaml")
    assert summarize(verify_gains(realtime)) == {
        "observer": True,
        "controller": True,
        "loop": True,
        "gaps": True,
    }
    for gains in (default, realtime):
        ax, dt = gains.axes[0], gains.sample_period
        d = delay_margin(ax, gains.a, dt)
        assert np.abs(np.linalg.eigvals(sampled_loop_matrix(ax, gains.a, dt, delay=d))).max() < 1
        assert (
            np.abs(np.linalg.eigvals(sampled_loop_matrix(ax, gains.a, dt, delay=d + 1))).max() >= 1
        )
    # the real-time design tolerates more latency than the default one
    assert (
        delay_margin(realtime.axes[0], realtime.a, 1e-3)
        > delay_margin(default.axes[0], default.a, 1e-3) + 2
    )


def test_bundled_gains_record_their_period_and_certified_delay():
    from microrobot_control.control.certificates import certified_delay

    for name, delay in (("gains.yaml", 16e-3), ("gains_realtime.yaml", 20e-3)):
        gains = read_gains(CONFIG_DIR / name)
        assert gains.certified_delay == certified_delay(gains) == pytest.approx(delay)


def test_the_schema_is_what_a_gains_file_holds(default_gains) -> None:
    """The nodes declare GAINS_SCHEMA's keys; a written gains file has exactly those keys, of
    those kinds and lengths, in each section."""
    from microrobot_control.control.gains import gains_to_dict, section_keys

    data = gains_to_dict(default_gains)
    for section in ("controller", "observer"):
        written = data[section]["ros__parameters"]
        keys = section_keys(section)
        assert {k.name for k in keys} == set(written)
        for key in keys:
            value = written[key.name]
            if key.kind == "doubles":
                assert isinstance(value, list) and len(value) == key.length, key
            else:
                kind = {"double": float, "bool": bool, "string": str}[key.kind]
                assert type(value) is kind, key
