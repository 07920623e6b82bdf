"""Fault injection on the plant's command path: delay and seeded random drops (numpy only).

The plant node passes each valid ``torque_command`` through :class:`CommandFaults` before it
uses it, so that a test (or an operator) can make the loop see a slow or lossy link without
touching the network: a command is dropped with probability ``drop_probability``, and a kept
one becomes the plant's latest command ``delay`` s of plant time after it arrived. With the
defaults (no delay, no drop) a command passes through at once and unchanged. See
``docs/safety.md`` ("Fault injection").
"""

from __future__ import annotations

from collections import deque

import numpy as np

from sea_plant.validation import check_scalar

#: Defaults of the fault options: no fault.
DEFAULT_COMMAND_DELAY_S = 0.0
DEFAULT_DROP_PROBABILITY = 0.0
DEFAULT_FAULT_SEED = 0


class CommandFaults:
    """Delays and drops commands; the drop pattern depends only on the seed.

    Parameters
    ----------
    delay : float
        Delay ``d`` of each kept command, s of the caller's clock (the plant's time), in
        ``[0, inf)``; rounded to whole nanoseconds.
    drop_probability : float
        Probability ``p`` that a command is dropped, in ``[0, 1]``.
    seed : int
        Seed of the drop draws. One uniform draw ``r_j`` is made per command ``j`` whatever
        ``p`` is, and command ``j`` is dropped when ``r_j < p``: the same seed gives the same
        draws, so the same drops for the same ``p``, and the commands dropped with ``p`` are
        among those dropped with any larger ``p``.

    Raises
    ------
    ParameterError
        ``delay`` or ``drop_probability`` out of range (named ``command_delay``,
        ``command_drop_probability``, as the plant's parameters).

    Notes
    -----
    Commands keep their order: a command received at ``t`` is due at ``max(t + d, due time of
    the previous one)``, so that a change of ``d`` at run time never reorders them.
    """

    def __init__(
        self,
        delay: float = DEFAULT_COMMAND_DELAY_S,
        drop_probability: float = DEFAULT_DROP_PROBABILITY,
        seed: int = DEFAULT_FAULT_SEED,
    ) -> None:
        self._rng = np.random.default_rng(seed)
        self._queue: deque[tuple[int, np.ndarray]] = deque()
        self._last_due_ns: int | None = None
        self.delay_ns = 0
        self.drop_probability = 0.0
        self.configure(delay, drop_probability)
        #: Commands offered to :meth:`put`, and those dropped.
        self.offered = 0
        self.dropped = 0

    def configure(self, delay: float | None = None, drop_probability: float | None = None) -> None:
        """Change the delay (s) and/or the drop probability; None keeps the present value."""
        if delay is not None:
            self.delay_ns = round(check_scalar("command_delay", delay, 0.0) * 1e9)
        if drop_probability is not None:
            self.drop_probability = check_scalar(
                "command_drop_probability", drop_probability, 0.0, 1.0
            )

    @property
    def active(self) -> bool:
        """Whether a fault is configured (a delay or a non-zero drop probability)."""
        return self.delay_ns > 0 or self.drop_probability > 0.0

    @property
    def pending(self) -> int:
        """Kept commands not due yet."""
        return len(self._queue)

    def put(self, now_ns: int, u: np.ndarray) -> bool:
        """Offer a command received at ``now_ns``; False if it is dropped.

        A kept command is due at ``now_ns + delay`` (see the class notes); :meth:`take`
        hands it out then.
        """
        self.offered += 1
        if self._rng.random() < self.drop_probability:
            self.dropped += 1
            return False
        due = now_ns + self.delay_ns
        if self._last_due_ns is not None:
            due = max(due, self._last_due_ns)
        self._last_due_ns = due
        self._queue.append((due, u))
        return True

    def clear(self) -> None:
        """Forget the commands not due yet (the brake engaged: they must never apply)."""
        self._queue.clear()
        self._last_due_ns = None

    def take(self, now_ns: int) -> np.ndarray | None:
        """The newest command due at ``now_ns`` (older due ones are superseded), or None."""
        latest = None
        while self._queue and self._queue[0][0] <= now_ns:
            latest = self._queue.popleft()[1]
        return latest
