"""Command-line subcommands of `vtt`, one module each (see `services.cli`)."""
