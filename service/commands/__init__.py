"""Subcommands of the `demeanor` command line, one module each."""
