"""Benchmarks: each module is a `vtt bench <name>` subcommand that prints its figures.

They are never timed tests; measured numbers go to docs/RESULTS.md with the command.
"""
