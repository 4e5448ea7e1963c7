"""Floating-point types of the device state.

Positions move by nanometres per step in a quasi-static test (0.05 m/s times dt of about 1e-7 s)
while coordinates are millimetres: float32 would round those steps away, so the state is float64.
Every kernel takes its types from here so that a mixed-precision variant is one edit.
"""
import warp as wp

scalar = wp.float64
vec3 = wp.vec3d
quat = wp.quatd
mat33 = wp.mat33d
