"""swarmctl: vertical-velocity synchronization of a PX4 drone network (leader PID, follower DMRAC).

Importing swarmctl asks OpenBLAS for one thread (``OPENBLAS_NUM_THREADS=1``) unless the variable is
already set: after every BLAS call large enough to use them, OpenBLAS's worker threads spin on the
other cores for a while, and beside a real-time control loop that is a core taken from it (measured
here: a 200x200 product every 50 ms cost 2.77 s of CPU in 2.53 s of wall time, 0.15 s with one
thread; docs/performance.md). It takes effect where swarmctl is imported before numpy: the CLI, the
agents, the mock fleet, the tests. Set the variable yourself to give ``swarmctl identify`` more.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
