"""peak_rss_mb: the process's own high-water mark, not its parent's."""

import subprocess
import sys

import numpy as np
import pytest

CHILD = """
import numpy as np
from aamr_pipeline.memory import peak_rss_mb
before = peak_rss_mb()
a = np.ones(int(sys.argv[1]) * 131072)  # MB of float64, touched
print(before, peak_rss_mb())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is Linux's")
def test_a_child_of_a_large_process_reports_its_own_peak():
    big = np.ones(400 * 131072)  # 400 MB held while the child starts
    out = subprocess.run(
        [sys.executable, "-c", "import sys\n" + CHILD, "150"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    before, after = float(out[0]), float(out[1])
    assert before < 200.0  # ru_maxrss would report the parent's 400 MB and more
    assert 140.0 < after - before < 170.0  # the child's own 150 MB array
    assert big.sum() == big.size
