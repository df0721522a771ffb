"""The commands' allocator: a large array freed is reused, not faulted in again page by page."""

import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc only")

_FAULTS_OF_A_SECOND_ARRAY = """
import contextlib, io, resource, sys
import numpy as np
if sys.argv[1] == "command":
    from workbench.cli import main
    with contextlib.redirect_stdout(io.StringIO()):
        main(["keys"])
faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.ones(2_500_000)   # 20 MB, about a 1 kHz minute's washout output
del a
before = faults()
a = np.ones(2_500_000)
print(faults() - before)
"""


def _faults(how: str) -> int:
    out = subprocess.run([sys.executable, "-c", _FAULTS_OF_A_SECOND_ARRAY, how], check=True,
                         capture_output=True, text=True)
    return int(out.stdout.split()[-1])


def test_a_command_reuses_a_freed_array_where_glibc_alone_faults_it_in_again():
    assert _faults("plain") > 0   # glibc's own thresholds: the array mapped, unmapped, faulted in anew
    assert _faults("command") == 0
