"""The worked examples in examples/ run as a user runs them and print what they say (the
physics checks inside them: RNEA/ABA consistency, the wheel loads carrying the weight)."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.slow
def test_core_api_example():
    out = subprocess.run([sys.executable, str(EXAMPLES / "core_api.py")], capture_output=True, text=True,
                         timeout=600, check=True).stdout
    support = float(re.search(r"base support force (\S+) N", out).group(1))
    weight = float(re.search(r"against the weight (\S+) N", out).group(1))
    assert support == pytest.approx(weight, rel=1e-6)  # RNEA at rest holds exactly the weight
    assert float(re.search(r"largest acceleration (\S+)", out).group(1)) < 1e-9
    loads = float(re.search(r"sum (\S+) N against", out).group(1))
    assert loads == pytest.approx(weight, rel=0.02)  # on average the wheels carry the machine
    assert float(re.search(r"x = (\S+) m", out).group(1)) > 1.0  # it drove forward
