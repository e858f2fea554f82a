"""Processes that wire the `vtt` library to the wire contract (`proto`), metrics and disk."""
