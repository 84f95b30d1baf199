"""Lock-step bookkeeping: a step's inputs joined by stamp in any order; a step answered once."""

from __future__ import annotations

import doctest
import itertools

import pytest

from microrobot_control.live import stamps
from microrobot_control.live.stamps import StampJoin, StepAnswers, StepKind


def test_doctests() -> None:
    assert doctest.testmod(stamps).failed == 0


def test_join_releases_a_stamp_once_all_inputs_are_in_whatever_the_order() -> None:
    arrivals = [("command", 3, "u3"), ("position", 3, "p3"), ("command", 4, "u4")]
    for order in itertools.permutations(arrivals):
        join = StampJoin(("command", "position"))
        released = [(s, out) for name, s, v in order if (out := join.add(name, s, v)) is not None]
        assert released == [(3, {"command": "u3", "position": "p3"})]
        assert len(join) == 1  # step 4 still waits for its measurement


def test_join_keeps_the_latest_value_of_an_input_and_forgets_answered_steps() -> None:
    join = StampJoin(("a", "b"))
    join.add("a", 1, "first")
    join.add("a", 1, "again")
    assert join.add("b", 1, "b1") == {"a": "again", "b": "b1"}
    join.add("a", 2, "x")
    join.add("b", 5, "y")
    join.forget_through(4)
    assert len(join) == 1
    assert join.add("a", 5, "z") == {"a": "z", "b": "y"}


def test_join_drops_the_oldest_stamp_beyond_its_capacity() -> None:
    join = StampJoin(("a", "b"), capacity=2)
    for stamp in (1, 2, 3):
        join.add("a", stamp, stamp)
    assert len(join) == 2 and join.dropped == 1
    assert join.add("b", 1, "late") is None  # step 1 was dropped: it waits anew
    assert join.add("b", 3, "b3") == {"a": 3, "b": "b3"}


def test_join_refuses_unknown_inputs_and_bad_settings() -> None:
    with pytest.raises(KeyError, match="'c' is not an input"):
        StampJoin(("a", "b")).add("c", 0, None)
    with pytest.raises(ValueError, match="two or more distinct"):
        StampJoin(("a", "a"))
    with pytest.raises(ValueError, match="capacity"):
        StampJoin(("a", "b"), capacity=0)


def test_step_answers_tell_new_repeated_and_old_steps() -> None:
    answers = StepAnswers()
    assert answers.kind(0) is StepKind.NEW
    answers.record(0, "zero")
    answers.record(5, "five")
    assert [answers.kind(s) for s in (4, 5, 6)] == [StepKind.OLD, StepKind.REPEAT, StepKind.NEW]
    assert answers.answer == "five"
    with pytest.raises(ValueError, match="answered after step 5"):
        answers.record(5, "five again")
