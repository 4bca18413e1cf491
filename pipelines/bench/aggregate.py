"""Benchmark: `forgevla aggregate` time and peak memory versus an in-memory numpy weighted mean.

Synthetic model of D = 50 M float32 parameters in 50 tensors of 1000 x 1000 (a checkpoint of 200 MB) and
N = 2, 4, 8, 16 update files of the same size, generated once into the work folder. For every N, in
back-to-back rounds (each command a fresh process, files warm in the page cache):
  forgevla - `forgevla aggregate --strategy forgevla` (validation, Gram pass, N x N solve, sum pass,
             bank refresh, atomic write + fsync, report);
  fedavg   - `forgevla aggregate --strategy fedavg` (the same, the sum fused into the Gram pass);
  numpy    - the floor a Flower user has: load every update into memory, convert to numpy, weighted
             mean layer by layer as `flwr.server.strategy.aggregate.aggregate` does, add, torch.save.
Wall time includes process start and imports for all three; peak RSS is the process's ru_maxrss (which
includes the ~270 MiB of Python + torch + forgevla's imports: the table's "x model" counts them too).
Not a test.

    python pipelines/bench/aggregate.py [--work build/bench/aggregate] [--clients 2,4,8,16] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("OMP_NUM_THREADS", "1")

TENSORS, SIDE = 50, 1000
NUMPY_MEAN = r"""
import sys
from functools import reduce
import numpy as np, torch
glob, out, updates = sys.argv[1], sys.argv[2], sys.argv[3:]
base = torch.load(glob, weights_only=True)
results = []
for path in updates:
    u = torch.load(path, weights_only=True)
    names = sorted(u["delta"])
    results.append(([u["delta"][k].numpy() for k in names], u["num_samples"]))
total = sum(n for _, n in results)
weighted = [[layer * n for layer in layers] for layers, n in results]
mean = [reduce(np.add, layer_updates) / total for layer_updates in zip(*weighted)]
for k, m in zip(names, mean):
    base["params"][k] = base["params"][k] + torch.from_numpy(m)
torch.save(base, out)
"""


def make_data(work: Path, n_max: int) -> None:
    import torch

    from forgevla_cli.federated.checkpoint import FORMAT, save_checkpoint
    from forgevla_cli.federated.update import FORMAT as UPDATE_FORMAT
    from forgevla_cli.federated.update import save_update
    from forgevla_cli.fsutil import file_sha256

    work.mkdir(parents=True, exist_ok=True)
    names = [f"layers.{k:02d}.weight" for k in range(TENSORS)]
    glob = work / "global-0000.pt"
    if not glob.exists():
        g = torch.Generator().manual_seed(0)
        params = {k: torch.randn(SIDE, SIDE, generator=g) * 0.02 for k in names}
        bank = torch.nn.functional.normalize(torch.randn(16, 128, generator=g), dim=1)
        ckpt = {"format": dict(FORMAT), "round": 0, "config": {}, "instructions": [str(i) for i in range(16)],
                "params": params, "trainable": names, "bank": bank, "norm": {}, "classifier_sha256": "",
                "parent_sha256": ""}  # fmt: skip
        save_checkpoint(glob, ckpt)
    sha = file_sha256(glob)
    for i in range(n_max):
        path = work / f"update-{i:02d}.pt"
        if path.exists():
            continue
        g = torch.Generator().manual_seed(100 + i)
        delta = {k: torch.randn(SIDE, SIDE, generator=g) * 1e-3 for k in names}
        counts = torch.zeros(16, dtype=torch.int64)
        counts[i % 16] = 5
        save_update(path, {"format": dict(UPDATE_FORMAT), "round": 0, "base_sha256": sha, "client": f"site-{i:02d}",
                           "num_samples": 1000 + 10 * i, "delta": delta, "prototypes": torch.randn(16, 128),
                           "prototype_counts": counts, "metrics": {}, "config": {}})  # fmt: skip
        print(f"  wrote {path.name}", flush=True)


def measure(cmd: list[str]) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB) of one command in a fresh process."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    err = proc.stderr.read().decode() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd[:4])} ... failed: {err[-600:]}")
    return wall, usage.ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("build/bench/aggregate"))
    ap.add_argument("--clients", default="2,4,8,16")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--make-data", type=int, metavar="N", help=argparse.SUPPRESS)
    args = ap.parse_args()
    work = args.work.resolve()
    if args.make_data:
        make_data(work, args.make_data)
        return
    counts = [int(x) for x in args.clients.split(",")]
    machine = f"{platform.machine()} {platform.processor() or ''}".strip()
    print(f"# {machine}, {os.cpu_count()} cores, Python {platform.python_version()}", flush=True)
    # in a child process: a parent that held the data would lend its resident set to every child's
    # ru_maxrss (fork/vfork accounting), and this process measures its children's peaks
    subprocess.run([sys.executable, __file__, "--work", str(work), "--make-data", str(max(counts))], check=True)
    model_mib = (work / "global-0000.pt").stat().st_size / 2**20
    print(f"model: {TENSORS * SIDE * SIDE / 1e6:.0f} M float32 parameters, {model_mib:.0f} MiB", flush=True)
    out = work / "out"
    py = sys.executable
    print("\n| N | forgevla s | fedavg s | numpy mean s | forgevla / fedavg | fedavg / numpy | peak RSS MiB "
          "forgevla / fedavg / numpy | x model |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for n in counts:
        ups = [str(work / f"update-{i:02d}.pt") for i in range(n)]
        runs: dict[str, list[tuple[float, float]]] = {"forgevla": [], "fedavg": [], "numpy": []}
        for _ in range(args.repeats):
            for name in runs:
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir()
                target = str(out / "global-0001.pt")
                if name == "numpy":
                    cmd = [py, "-c", NUMPY_MEAN, str(work / "global-0000.pt"), target, *ups]
                else:
                    cmd = [py, "-m", "forgevla_cli", "-q", "aggregate", *ups, "--global", str(work / "global-0000.pt"),
                           "--out", target, "--strategy", name]  # fmt: skip
                runs[name].append(measure(cmd))
        t = {k: statistics.median(w for w, _ in v) for k, v in runs.items()}
        m = {k: max(r for _, r in v) for k, v in runs.items()}
        # ratios of the runs made back to back in each repeat, then their median and range
        r1 = [a[0] / b[0] for a, b in zip(runs["forgevla"], runs["fedavg"], strict=True)]
        r2 = [a[0] / b[0] for a, b in zip(runs["fedavg"], runs["numpy"], strict=True)]
        q1 = f"{statistics.median(r1):.2f} ({min(r1):.2f}-{max(r1):.2f})"
        q2 = f"{statistics.median(r2):.2f} ({min(r2):.2f}-{max(r2):.2f})"
        print(f"| {n} | {t['forgevla']:.2f} | {t['fedavg']:.2f} | {t['numpy']:.2f} | {q1} "
              f"| {q2} | {m['forgevla']:.0f} / {m['fedavg']:.0f} / {m['numpy']:.0f} | "
              f"{m['forgevla'] / model_mib:.1f} / {m['fedavg'] / model_mib:.1f} / {m['numpy'] / model_mib:.1f} |",
              flush=True)  # fmt: skip
    shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
