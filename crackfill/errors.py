"""The project's one exception type for errors a user can cause and fix."""

from __future__ import annotations


class CrackfillError(Exception):
    """A user-facing error: a bad file, a point out of reach, no crack found, a robot refusal.

    The message names the file, key, point or line, and what to do. The command line prints
    it as one line (no traceback) and exits with status 1.
    """


class NothingToFill(CrackfillError):
    """Every crack was left out by a setting the user chose (hairlines with ``[plan] hairline
    = "skip"``): the job stops as the station file asks, which is not a failure. The command
    line prints it as any other error; the bench counts the run as skipped, not failed."""


class CrackfillWarning(UserWarning):
    """Something the user should know that does not stop the work (an overfill, a stroke left
    out). The command line prints each as one ``crackfill: warning:`` line."""
