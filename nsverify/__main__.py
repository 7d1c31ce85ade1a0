"""``python -m nsverify`` runs the command line."""

from nsverify.cli import entry_point

entry_point()
