"""workbench: offline design and tuning of motion-simulator cueing.

Data flow, one sub-package per stage::

    sources -> cueing -> platforms -> tracking -> evaluation -> tuning -> reports
    (vehicle    (washout)  (kinematics, (what axes   (limits,      (search)  (files,
     motion)                IK)          can do)      fidelity)              plots)

``workbench.chain`` runs one study through the stages, for every platform and cueing algorithm
of ``workbench.registry``; ``workbench.cli`` is a thin command-line layer over it.
"""

import os

# BLAS single-threaded unless the user says otherwise (read when numpy or CasADi first loads its
# BLAS, so this holds for the CLI and for programs that import workbench first): every BLAS call
# here is on vectors or small matrices, where threads buy nothing, and on a busy machine
# OpenBLAS' threads wait on each other: np.dot of 60,000 numbers took 34 ms instead of 0.02 ms,
# and `run`'s chain at 1 kHz 1.44 s instead of 0.41 s beside a test run (measured, 2 cores).
# The parallelism is the tuning's worker processes (``workers.one_blas_thread``).
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")
del _variable

__version__ = "0.1.0"
