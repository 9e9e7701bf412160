"""Run a test script in a fresh process with two numba threads (thread-count independence tests)."""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_with_two_numba_threads(script: str, timeout: float = 600) -> str:
    """Run ``script`` under ``NUMBA_NUM_THREADS=2`` with the repository importable; its stdout.

    Fails the calling test with the script's stderr when it exits with an error.
    """
    env = {**os.environ, "NUMBA_NUM_THREADS": "2",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout
