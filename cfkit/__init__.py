"""cfkit: LED-state pretext learning of drone-to-drone visual localization for Crazyflie nano-drones.

`import cfkit` stays cheap: heavy dependencies (torch, OpenCV, cflib, rerun) are imported by the
subpackages that need them.
"""

__version__ = "0.1.0"
