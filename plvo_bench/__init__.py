"""plvo-bench: stereo point+line visual odometry benchmark on Mitsuba-rendered drives.

Layers (each talks to the next through plain dataclasses):
world -> render -> dataset -> features/matching -> vo -> eval -> harness
"""

__version__ = "0.1.0"
