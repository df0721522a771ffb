"""workbench: offline design and tuning of motion-simulator cueing.

Data flow, one sub-package per stage::

    sources -> cueing -> platforms -> tracking -> evaluation -> tuning -> reports
    (vehicle    (washout)  (kinematics, (what axes   (limits,      (search)  (files,
     motion)                IK)          can do)      fidelity)              plots)

``workbench.chain`` runs one study through the stages, for every platform and cueing algorithm
of ``workbench.registry``; ``workbench.cli`` is a thin command-line layer over it.
"""

__version__ = "0.1.0"
