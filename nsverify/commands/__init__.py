"""Implementations of the CLI subcommands (argument parsing stays in ``nsverify.cli``)."""
