"""keep_freed_memory: a frame's freed arrays stay mapped for the next frame (no fresh page faults),
checked in fresh interpreters, since the setting is process-wide."""

from __future__ import annotations

import os
import subprocess
import sys

# A frame as the pipeline's: eight 3 MB arrays written, then all freed (below numpy's 4 MB
# huge-page cut, so every page is a 4 KiB fault when fresh). Prints page faults per frame.
FRAMES = """
import resource, sys
import numpy as np
from stereogrid.runtime.memory import keep_freed_memory
print(keep_freed_memory())
def frame():
    arrays = [np.full(3 << 20, i, np.uint8) for i in range(8)]
    return sum(int(a[-1]) for a in arrays)
for _ in range(3):
    frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    frame()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10)
"""


def _run(env_extra: dict[str, str]) -> tuple[str, float]:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("GLIBC_TUNABLES", "MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_")
    }
    env.update(env_extra)
    out = subprocess.run(
        [sys.executable, "-c", FRAMES], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    return out[0], float(out[1])


def test_freed_frames_stay_mapped_for_the_next_frame():
    kept, faults = _run({})
    assert kept == "True"
    assert faults < 100, f"{faults:.0f} page faults per frame with the memory kept"


def test_without_it_every_frame_touches_fresh_pages():
    # the pattern above is one that glibc's own thresholds trim: what the setting is for
    kept, faults = _run({"STEREOGRID_KEEP_FREED_MEMORY": "0"})
    assert kept == "False"
    assert faults > 3000, f"only {faults:.0f} page faults per frame without the setting"


def test_a_users_own_malloc_settings_win():
    kept, faults = _run({"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=131072"})
    assert kept == "False"
    assert faults > 3000
