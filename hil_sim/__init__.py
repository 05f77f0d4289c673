"""Simulated Mars rover world for software-in-the-loop runs.

The renderer's numba kernels run on GNU OpenMP threads. By default those threads spin for milliseconds
after each parallel region, which on a 2-core machine takes the CPU from the flight software and from
the next frame's sensor model; passive waiting hands it back at once. Set before numba loads OpenMP.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
