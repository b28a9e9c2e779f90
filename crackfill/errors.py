"""The project's one exception type for errors a user can cause and fix."""

from __future__ import annotations


class CrackfillError(Exception):
    """A user-facing error: a bad file, a point out of reach, no crack found, a robot refusal.

    The message names the file, key, point or line, and what to do. The command line prints
    it as one line (no traceback) and exits with status 1.
    """


class CrackfillWarning(UserWarning):
    """Something the user should know that does not stop the work (an overfill, a stroke left
    out). The command line prints each as one ``crackfill: warning:`` line."""
