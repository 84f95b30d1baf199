"""Lock-step bookkeeping by stamp: joining a step's inputs, and answering a step once.

In lock-step the plant publishes step k (stamp t_k) and waits for the applied gradient stamped
t_k; a step that gets no answer in time is published again. Every node downstream must then
decide by stamps alone, never by the order its inputs arrive in, by a clock subscription or by
wall time, so that a seed fixes every bit of a run whatever the load:

* :class:`StampJoin`: a step's inputs from several topics (the coil driver's command and the
  measurement it is allocated at), released together once all of them with that stamp are in.
* :class:`StepAnswers`: the last step a node answered and what it answered, so that a step
  published again is answered again with the same bytes, without doing the step's work twice
  (the coil driver's allocation and copper heating), and older steps are recognised as such.

Plain Python, no rclpy: the nodes wrap these.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum
from typing import Any


class StampJoin:
    """Values of several named inputs, held by stamp until every input of a stamp has arrived.

    Parameters
    ----------
    inputs : iterable of str
        The names of the inputs a step needs (e.g. ``("command", "position")``).
    capacity : int, keyword-only
        Stamps held at most; beyond it the oldest incomplete stamp is dropped and counted in
        `dropped` (an input whose partner never came: a measurement whose command the
        controller never sent, or a command of a step the plant never published).

    Examples
    --------
    >>> join = StampJoin(("command", "position"))
    >>> join.add("position", 5, "p") is None
    True
    >>> join.add("command", 5, "u")
    {'position': 'p', 'command': 'u'}
    """

    def __init__(self, inputs: Iterable[str], *, capacity: int = 2000) -> None:
        self.inputs = tuple(inputs)
        if len(self.inputs) < 2 or len(set(self.inputs)) != len(self.inputs):
            raise ValueError(f"inputs must be two or more distinct names, got {self.inputs!r}")
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity!r}")
        self.capacity = int(capacity)
        self._held: dict[int, dict[str, Any]] = {}
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._held)

    def add(self, name: str, stamp: int, value: Any) -> dict[str, Any] | None:
        """Hold ``value`` as input ``name`` of step ``stamp`` [ns].

        Returns
        -------
        dict or None
            Every input of that stamp, by name, once this one completes it (the stamp is then
            released); None while an input is missing. A second value for the same input and
            stamp replaces the first (a step published again carries the same values).

        Raises
        ------
        KeyError
            If ``name`` is not one of `inputs`.
        """
        if name not in self.inputs:
            raise KeyError(f"{name!r} is not an input of this join ({', '.join(self.inputs)})")
        held = self._held.get(stamp)
        if held is None:
            held = self._held[stamp] = {}
        held[name] = value
        if len(held) == len(self.inputs):
            del self._held[stamp]
            return held
        if len(self._held) > self.capacity:
            del self._held[min(self._held)]
            self.dropped += 1
        return None

    def forget_through(self, stamp: int) -> None:
        """Drop every held stamp up to and including ``stamp`` (steps already answered)."""
        for old in [s for s in self._held if s <= stamp]:
            del self._held[old]


class StepKind(Enum):
    """How a stamp relates to the steps already answered (see :class:`StepAnswers`)."""

    NEW = "new"  #: after the last answered step: to be worked out
    REPEAT = "repeat"  #: the last answered step, published again: answer it again
    OLD = "old"  #: before the last answered step: the plant has moved on, ignore it


class StepAnswers:
    """The last step answered and its answer, so that a repeated step gets the same answer.

    Examples
    --------
    >>> answers = StepAnswers()
    >>> answers.kind(10)
    <StepKind.NEW: 'new'>
    >>> answers.record(10, "u10")
    >>> answers.kind(10), answers.answer
    (<StepKind.REPEAT: 'repeat'>, 'u10')
    >>> answers.kind(9)
    <StepKind.OLD: 'old'>
    """

    def __init__(self) -> None:
        self.stamp: int | None = None
        self.answer: Any = None
        self.repeats = 0  #: repeated steps answered again

    def kind(self, stamp: int) -> StepKind:
        """Whether step ``stamp`` [ns] is new, the last one again, or older."""
        if self.stamp is None or stamp > self.stamp:
            return StepKind.NEW
        return StepKind.REPEAT if stamp == self.stamp else StepKind.OLD

    def record(self, stamp: int, answer: Any) -> None:
        """Step ``stamp`` was answered with ``answer``.

        Raises
        ------
        ValueError
            If ``stamp`` is not after the last answered step (a step is answered once).
        """
        if self.stamp is not None and stamp <= self.stamp:
            raise ValueError(f"step {stamp} answered after step {self.stamp}")
        self.stamp, self.answer = stamp, answer
