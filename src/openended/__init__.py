"""openended: open-ended reinforcement learning in JAX."""

import os as _os

# JAX's CPU linear algebra (Cholesky and its gradient, triangular and linear solves: PB2's GP
# fit, Algorithm 12's context estimate) calls LAPACK through scipy's OpenBLAS, whose worker
# threads busy-wait. On these small matrices a call is microseconds of work, and on a loaded
# machine the spinning costs milliseconds: a 64 x 64 triangular solve with a matrix right-hand
# side took 7.8 ms with OpenBLAS' default threads and 0.033 ms with one, and a PB2 decision
# 3.4 s against 0.04 s (docs/benchmarks.md, "PB2 decisions and OpenBLAS threads"). The heavy
# work runs in XLA's own thread pool, which this does not touch. It applies to the OpenBLAS
# libraries loaded after this import (the one JAX uses loads with jax); a value the user set
# wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
