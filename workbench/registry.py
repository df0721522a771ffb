"""Which platform and cueing algorithm a study names: ``platform.type`` and ``cueing.algorithm``.

A new platform or cueing algorithm is one module and one line here. Entries name the class as
"module:attribute" and are imported on first use, so reading a study file loads only what it uses.

A platform spec is a frozen dataclass with ``type``, ``sections`` (top-level study sections it
reads besides [platform]), ``default_cueing``, ``tolerances`` ([tune] keys bounding its
deviations, with defaults), ``parse(platform_table, sections, where)`` (validates, raises
InputError naming file and key), ``build()`` -> ``platforms.base.Platform`` and ``as_table()``.
A cueing spec is the algorithm's parameter dataclass with ``algorithm``, ``gravity_mps2``,
``build(platform, study)`` -> ``cueing.base.CueingAlgorithm`` and ``slowest_decay_radps()``; optionally
``linear_response(cue_in, cue_out, omega_radps, realised)`` (the OMCT's linearised twin).
The contract suites in tests/test_contracts.py run over every entry.
"""

from __future__ import annotations

import importlib

__all__ = ["CUEING", "PLATFORMS", "cueing_class", "platform_class"]

PLATFORMS = {
    "pneumatic_3dof": "workbench.platforms.pneumatic_3dof:Pneumatic3DofSpec",
    "serial_robot": "workbench.platforms.serial_robot:SerialRobotSpec",
    "stewart_6dof": "workbench.platforms.stewart_6dof:Stewart6DofSpec",
}
CUEING = {
    "classical": "workbench.cueing.classical:ClassicalWashoutParams",
    "cylindrical": "workbench.cueing.cylindrical:CylindricalWashoutParams",
    "mpc": "workbench.cueing.mpc:MpcParams",
}


def _load(entry: str) -> type:
    module, name = entry.split(":")
    return getattr(importlib.import_module(module), name)


def platform_class(name: str) -> type:
    """The spec class of ``platform.type = name`` (KeyError if not registered)."""
    return _load(PLATFORMS[name])


def cueing_class(name: str) -> type:
    """The parameter class of ``cueing.algorithm = name`` (KeyError if not registered)."""
    return _load(CUEING[name])
