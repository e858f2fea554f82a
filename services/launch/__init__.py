"""Supervising role processes on one host: `vtt up`, the test and bench harness, their lifelines, ports and exit watchdog."""
