"""workbench: offline design and tuning of motion-simulator cueing.

Data flow, one sub-package per stage::

    sources -> cueing -> platforms -> evaluation -> reports
    (vehicle    (washout)  (kinematics) (limits,      (files,
     motion)                             fidelity)     plots)

``workbench.pipeline`` wires the stages together for one study; ``workbench.cli`` is a thin
command-line layer over it.
"""

__version__ = "0.1.0"
