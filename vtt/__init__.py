"""The ML core of VTT-SLAC: tasks, models, the SLAC agent and replay data structures.

Usable as a plain library; it never imports `services` or Zenoh.
"""

__version__ = "0.1.0"
