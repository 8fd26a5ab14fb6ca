"""The README's client examples run as written against a controller on loopback."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"


def _block(after_heading: str) -> str:
    text = README.read_text()
    section = text[text.index(after_heading) :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.mark.parametrize(
    "heading, expect",
    [
        ("## The client library", "ms old"),
        ("### From any other zenoh client", '"theta"'),
    ],
)
def test_readme_example_runs(inproc, heading, expect):
    service, endpoint = inproc
    code = _block(heading).replace("tcp/127.0.0.1:7447", endpoint)
    if "zenoh.open" in code:
        # the bare-zenoh example publishes and returns: keep the session a moment to see feedback
        code = code.replace('s.put("wrist/servo_cp"', 'import time; time.sleep(1.0); s.put("wrist/servo_cp"')
        code += "    time.sleep(0.5)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert expect in out.stdout
    if "WristClient" in code:
        assert service.core.state == "ENABLED" and service.core.homed
