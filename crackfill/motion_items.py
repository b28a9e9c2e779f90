"""The motion items of a program and the timed run that :mod:`crackfill.motion` makes of them.

:class:`Move` (``movel`` and ``movep``, the :data:`LINEAR_KINDS`, and ``movej``), :class:`Wait`
and :class:`Event` are what :func:`crackfill.fillplan.plan_items` and the URScript interpreter
list; :func:`crackfill.motion.run_motion` times them into a :class:`Motion`, or raises
:class:`MotionTooLong`. When an item starts, ends or fires is stated in
:mod:`crackfill.motion`'s doc.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackfill.errors import CrackfillError

__all__ = ["Move", "Wait", "Event", "Motion", "MotionTooLong", "LINEAR_KINDS"]

LINEAR_KINDS = ("movel", "movep")
_KINDS = LINEAR_KINDS + ("movej",)


@dataclass(frozen=True)
class Move:
    """One motion statement.

    Attributes
    ----------
    kind : str
        ``"movel"``, ``"movep"`` or ``"movej"``.
    target : ndarray
        (4, 4) ``T_base_tcp`` for movel/movep (or (6,) joints, moved to their forward
        kinematics); (6,) joint angles in rad for movej (or a (4, 4) pose, solved by IK).
    v : float
        TCP speed in m/s (movel/movep) or the leading joint's speed in rad/s (movej).
    a : float
        m/s^2 or rad/s^2.
    r : float
        Blend radius, m.
    line : int
        Source line (for messages), 0 if none.
    """

    kind: str
    target: np.ndarray
    v: float
    a: float
    r: float = 0.0
    line: int = 0


@dataclass(frozen=True)
class Wait:
    """Hold the position for ``seconds``."""

    seconds: float
    line: int = 0


@dataclass(frozen=True)
class Event:
    """A zero-duration statement (I/O, textmsg); see crackfill.motion for when it fires."""

    name: str
    value: object = None
    line: int = 0


class MotionTooLong(CrackfillError):
    """A run that needs more samples than allowed, or a clock past what float64 times hold.

    Attributes: ``line`` (of the item where the limit was passed, 0 if none), ``reason``.
    """

    def __init__(self, item, index: int, reason: str):
        self.line = getattr(item, "line", 0) or 0
        self.reason = reason
        where = _where(item, index) if item is not None else "the end"
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True, eq=False)
class Motion:
    """A sampled run of motion items.

    Attributes
    ----------
    t : (K,) float
        Sample times, s: ``k * dt`` for increasing ticks ``k`` (every tick with
        ``sampling="ticks"``; see crackfill.motion for the others).
    P_base_tcp : (K, 3) float
        TCP positions, base frame, m.
    speed : (K,) float
        TCP path speed, m/s (exact for linear moves, finite differences for movej).
    events : list of (float, Event)
        Each event with the time it fired, in program order.
    arrive : (n_moves,) float
        Time each Move reaches its target (for a blended target: the middle of its blend).
    duration : float
        Time the last item ends, on the tick grid (``t[-1]``), s.
    q_end : (6,) float
        Joint angles at the end.
    spans : (n_items, 2) float
        Start and end time of every item (an Event: its firing time twice).
    R_base_tcp : (K, 3, 3) float or None
        TCP orientations, when asked for.
    """

    t: np.ndarray
    P_base_tcp: np.ndarray
    speed: np.ndarray
    events: list
    arrive: np.ndarray
    duration: float
    q_end: np.ndarray
    spans: np.ndarray
    R_base_tcp: np.ndarray | None = None

    def event_times(self, name: str) -> np.ndarray:
        """Times at which events called ``name`` fired."""
        return np.array([t for t, e in self.events if e.name == name], dtype=float)


def _where(item, index: int) -> str:
    return f"line {item.line}" if getattr(item, "line", 0) else f"item {index}"
