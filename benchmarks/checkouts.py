"""What the benchmarks share: running one of them in another checkout of fesrun, for figures side by side."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


def run_in(checkout: Path, script: str, *args: str) -> dict:
    """Run ``script`` (a path) with ``checkout`` first on the import path and ``--json``; return its last line, parsed.

    The benchmarks speak both this checkout's API and fesrun 0.1's, so an earlier version can be
    timed in the same run, on the same machine, under the same load.
    """
    env = dict(os.environ, PYTHONPATH=str(Path(checkout).resolve()) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, str(Path(script).resolve()), "--json", *args], env=env, cwd=checkout,
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])
