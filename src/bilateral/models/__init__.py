"""What the world is: robots, contact (3), time profiles, the plant (1); and the array operations of the equations.

Imports nothing from the simulation or the studies.
"""
