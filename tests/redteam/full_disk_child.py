"""Run the ``fesrun`` CLI with the disk filling up during the run (the full-disk tests).

Usage: ``python tests/redteam/full_disk_child.py LIMIT_BYTES fesrun-arguments...``

The checks before a run see the disk as it is; once they have passed, this process's file-size
limit (``RLIMIT_FSIZE``, what ``ulimit -f`` sets) drops to LIMIT_BYTES, as if another program
filled the disk while the participant was being stimulated. Python ignores SIGXFSZ, so a write
beyond the limit fails with EFBIG as one on a full disk fails with ENOSPC.
"""

import resource
import sys

import fesrun.experiments.identify as identify
import fesrun.experiments.trial as trial
from fesrun.cli import main


def limit_after(prepare, limit_bytes: int):
    def prepared_then_limited(*args, **kwargs):
        prepared = prepare(*args, **kwargs)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
        return prepared
    return prepared_then_limited


if __name__ == "__main__":
    limit = int(sys.argv[1])
    identify.prepare_identify = limit_after(identify.prepare_identify, limit)
    trial.prepare_trial = limit_after(trial.prepare_trial, limit)
    sys.argv = ["fesrun", *sys.argv[2:]]
    main()
