"""The floor of the LIBERO benchmark (pipelines/bench/sim.py --suite libero-goal), run by the LIBERO
venv's python: the worker's own Session (the same environment, fast rendering, frames turned upright)
stepped in-process, with no pipe. Prints one JSON line: steps and seconds.

    .venv-libero/bin/python pipelines/bench/libero_bare.py TASK STEPS SEED
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np

from forgevla_cli.sim.libero.worker import Session

task, steps, seed = (int(a) for a in sys.argv[1:4])
s = Session()
s.make({"task": task}, {})
s.reset({"init_state": 0}, {})
actions = np.random.default_rng(seed).uniform(-0.3, 0.3, size=(steps, 7)).astype(np.float32)
t0 = time.perf_counter()
for a in actions:
    s.step({"render": True}, {"action": a})
print(json.dumps({"steps": steps, "seconds": time.perf_counter() - t0}))
