"""Rover flight-software framework core.

The flight software is single-threaded by design (a rate-group scheduler), so linear-algebra libraries
are pinned to one thread before numpy loads: on a 2-core flight computer their worker threads only
contend with the scheduler, and multi-threaded reductions would make results depend on timing.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
