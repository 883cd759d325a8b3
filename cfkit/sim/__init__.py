"""The simulated world that stands in for the drones, the room and the AI-deck camera.

Only `cfkit.sim` itself and the CLI wiring import this package; recording and tracking code depend on
ports, never on the simulator.
"""
