"""A slow chunk commit that costs no CPU, for the batch-job tests: Python imports this file at
start-up (as ``sitecustomize``) when its folder leads PYTHONPATH, in `sweep run` and in the
workers of its batch jobs (which inherit the environment; a batch worker's command line sets
its own preload, so a Dask preload cannot reach it). The package never imports it.

Chosen by the JSON in $MAGPEND_TEST_SLOW_COMMIT, ``{"store": PATH, "delay_s": 3.0}``: each
``os.replace`` onto a file of the store's ``done`` array (a chunk commit's last write) waits
``delay_s`` first.
"""

from __future__ import annotations

import json
import os
import time

_SPEC = json.loads(os.environ.get("MAGPEND_TEST_SLOW_COMMIT") or "{}")

if _SPEC:
    _done = os.path.join(os.path.abspath(_SPEC["store"]), "done") + os.sep
    _replace = os.replace

    def _slow_replace(src, dst, *args, **kwargs):
        if os.path.abspath(os.fsdecode(os.fspath(dst))).startswith(_done):
            time.sleep(float(_SPEC["delay_s"]))
        return _replace(src, dst, *args, **kwargs)

    os.replace = _slow_replace
