"""What a run of the URScript interpreter gives back, and the errors that stop it.

:class:`Execution` holds the items of a run in program order with its :class:`Exit`, the TCP
it set and the joints each ``movej`` starts from; :class:`Unsupported` (a construct outside
the interpretable subset), :class:`ProgramError` (an error the robot would stop on too) and
:class:`TooLong` (past the limits of :mod:`crackfill.urscript.interpret`) name the line and
column where the run stopped. :mod:`crackfill.urscript.interpret` makes them and exports
them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from crackfill.errors import CrackfillError

__all__ = ["Unsupported", "TooLong", "ProgramError", "Exit", "Execution"]


class Unsupported(CrackfillError):
    """A construct outside the interpretable subset (not an error in the program).

    Attributes: ``construct`` (what it is, e.g. ``"popup"``), ``line``, ``col``, ``reason``
    (the message without ``FILE:LINE:COL:``).
    """

    def __init__(self, filename: str, line: int, col: int, construct: str, why: str = ""):
        self.reason = (f"{construct} is outside the interpretable subset"
                       + (f" ({why})" if why else ""))
        super().__init__(f"{filename}:{line}:{col}: {self.reason}")
        self.construct, self.line, self.col = construct, line, col


class TooLong(CrackfillError):
    """A program the interpreter stopped before its end (more than :data:`MAX_STEPS`
    statements or :data:`MAX_ITEMS` moves, waits and events), or whose timing needs more
    samples than :data:`MAX_SAMPLES`: not an error in the program, but what comes after was
    not run. ``FILE:LINE:COL: reason`` with ``line``, ``col``, ``reason`` and ``partial``:
    the :class:`Execution` up to the stop (exit kind ``"cut"``; None for a timing)."""

    def __init__(self, filename: str, line: int, col: int, reason: str, partial=None):
        super().__init__(f"{filename}:{line}:{col}: {reason}")
        self.line, self.col, self.reason, self.partial = line, col, reason, partial


class ProgramError(CrackfillError):
    """An error the robot would stop on too (unknown variable, index out of range,
    unreachable target...): ``FILE:LINE:COL: reason`` with ``line``, ``col``, ``reason``
    and, from :func:`run`, ``partial``: the :class:`Execution` of what ran before it."""

    def __init__(self, filename: str, line: int, col: int, reason: str):
        super().__init__(f"{filename}:{line}:{col}: {reason}")
        self.line, self.col, self.reason = line, col, reason
        self.partial = None


@dataclass(frozen=True)
class Exit:
    """Where the program stopped: ``kind`` is ``"end"`` (its end was reached), ``"halt"`` or
    ``"return"`` (from the program's own def), or ``"cut"`` (the interpreter's limits, in
    :attr:`TooLong.partial`); ``outputs`` maps ``(event name, n)`` of every
    digital output the program set to its last value."""

    kind: str
    line: int
    col: int
    outputs: dict


@dataclass(frozen=True, eq=False)
class Execution:
    """The result of :func:`run`.

    Attributes
    ----------
    items : tuple
        ``Move``/``Wait``/``Event`` in program order.
    exit : Exit
    T_flange_tcp : (4, 4) ndarray or None
        The TCP set by ``set_tcp`` before the first move (None: never set; the station's is
        then assumed). ``tcp_line`` is the line of that ``set_tcp``, 0 if none.
    q_before : dict
        Item index of each ``movej`` -> the joint angles (6,) it starts from (the previous
        target; the station's home before the first move).
    first_motion_is_movej : bool
    call_lines : tuple of int
        Per item, the line of the *outermost* user-function call that was running when the
        item was issued: the statement at the program's first level whose call led to it
        (``crackfill_process(8, [...], [...], [...])`` at line 45 for a ``movep`` at line 25
        inside that function); 0 for an item issued at the first level itself. The
        outermost call is the one whose arguments a program's author wrote, so it is where
        data at fault (a blend radius in a list) is found. Empty for an Execution built by
        hand.
    """

    items: tuple
    exit: Exit
    T_flange_tcp: np.ndarray | None
    tcp_line: int
    q_before: dict = field(default_factory=dict)
    first_motion_is_movej: bool = False
    call_lines: tuple = ()

    def call_line(self, k: int) -> int:
        """The line of the outermost user-function call that issued item ``k`` (0: none)."""
        return self.call_lines[k] if k < len(self.call_lines) else 0
