"""One BLAS thread per process (shared/blas.py): the loaded libraries are limited, later ones and children
inherit it through the libraries' variables, a variable the user set is kept."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from uarr.shared.blas import THREAD_VARS

PROBE = """
import json, numpy, scipy.linalg
from threadpoolctl import threadpool_info
from uarr.shared.blas import one_blas_thread
before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
limit = one_blas_thread()
import os
after = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
print(json.dumps({"before": before, "limit": limit, "after": after, "env": os.environ["OPENBLAS_NUM_THREADS"]}))
"""


def probe(**env: str) -> dict[str, object]:
    clean = {k: v for k, v in os.environ.items() if k not in THREAD_VARS} | env
    out = subprocess.run([sys.executable, "-c", PROBE], env=clean, capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def test_the_loaded_blas_libraries_are_limited_to_one_thread_and_children_inherit_it() -> None:
    r = probe()
    assert r["after"] and set(r["after"]) == {1}, r  # type: ignore[arg-type]
    assert r["limit"] == 1 and r["env"] == "1", r


def test_a_thread_count_the_user_set_is_kept() -> None:
    r = probe(OPENBLAS_NUM_THREADS="2")
    assert r["limit"] == 2 and r["env"] == "2", r
    assert set(r["after"]) <= {1, 2}, r  # type: ignore[arg-type]  # never above what the user asked for


def test_a_malformed_count_counts_as_unset() -> None:
    """A malformed value never stops a service at its start: it counts as unset."""
    r = probe(OPENBLAS_NUM_THREADS="lots")
    assert r["limit"] == 1 and set(r["after"]) == {1}, r  # type: ignore[arg-type]
