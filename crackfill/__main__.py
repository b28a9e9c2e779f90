"""``python -m crackfill`` runs the command line."""

from crackfill.cli import console

console()
