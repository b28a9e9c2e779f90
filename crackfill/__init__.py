"""crackfill: robotic crack repair from RGB-D detection to a checked URScript program."""

from crackfill.errors import CrackfillError

__version__ = "0.1.0"

__all__ = ["CrackfillError", "__version__"]
