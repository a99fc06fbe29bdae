"""The layers stay one-way: loading and running a trained run needs no training code."""

from __future__ import annotations

import subprocess
import sys


def test_runtime_does_not_import_training() -> None:
    code = (
        "import sys, posevox.runtime, posevox.runs; "
        "bad = sorted(m for m in sys.modules if m.startswith('posevox.training')); "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
