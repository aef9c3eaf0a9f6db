"""The command-line programs (``uav-*``).

Every program runs BLAS single-threaded unless the user sets the usual variables: the matrices here
are at most 48 x 48, where BLAS threads only spin and take the cores from the vehicle, the companion
and the log writer (README: uav-bench loop), and one thread keeps floating-point sums in the same
order in every process. This must run before numpy is imported, which is why it lives here.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
