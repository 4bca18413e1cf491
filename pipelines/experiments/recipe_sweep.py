"""The recipe sweep behind `make demo`'s defaults: federations on the demo's own annotated triplets.

Each recipe runs R rounds over the three demo sites through the library's own steps (`local_round`,
the one server step `server_step`), from a shared round-0 checkpoint (cold) or the server's warm start
on the seed set; its final global model gets 5 rollouts per task on the 9 tasks the sites hold (45), with
a Wilson 95% interval, and the global model's action error on the union of the sites' data after every
round. Resumable: a recipe whose result.json exists is not run again. Writes OUT/results.json and the
table of pipelines/experiments/RESULTS.md ("The recipe") as OUT/RECIPES.md.

    make demo                      # or pipelines/demo.sh build/demo: the annotated triplets
    python pipelines/experiments/recipe_sweep.py --demo build/demo --out build/exp/recipes [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

SITES = ("site-a", "site-b", "site-c")
EVAL_TASKS = tuple(range(9))
BASE: dict[str, Any] = {"rounds": 10, "epochs": 1, "lr": 1e-3, "alpha_cp": 0.2, "strategy": "fedavg",
                        "server_opt": "sgd", "server_lr": None, "pretrain": 0, "carry": False}  # fmt: skip
RECIPES: dict[str, dict[str, Any]] = {
    "previous demo (4 x 15 epochs, forgevla)": {"rounds": 4, "epochs": 15, "strategy": "forgevla"},
    "fedavg, 10 x 1 epoch": {},
    "fedavg, server lr 3": {"server_lr": 3.0},
    "fedavg, server lr 3, sites keep Adam": {"server_lr": 3.0, "carry": True},
    "forgevla, sites keep Adam": {"strategy": "forgevla", "carry": True},
    "warm start only (round 0)": {"pretrain": 20, "rounds": 0},
    "warm start + fedavg": {"pretrain": 20},
    "warm start + fedavg, server lr 3": {"pretrain": 20, "server_lr": 3.0},
    "warm start + fedavg, server lr 3, sites keep Adam": {"pretrain": 20, "server_lr": 3.0, "carry": True},
    "warm start + forgevla, sites keep Adam": {"pretrain": 20, "strategy": "forgevla", "carry": True},
    "warm start + fedavgm, sites keep Adam": {"pretrain": 20, "server_opt": "fedavgm", "carry": True},
    "warm start + fedavg, local lr 1e-4, sites keep Adam": {"pretrain": 20, "lr": 1e-4, "carry": True},
}


MARK_BEGIN, MARK_END = "<!-- recipe-sweep: begin -->", "<!-- recipe-sweep: end -->"
"""The part of pipelines/experiments/RESULTS.md this script writes (--write)."""


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% interval of a success rate over n rollouts (Wilson score)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def init(out: Path, pretrain: int) -> Path:
    from forgevla_cli.federated.checkpoint import save_checkpoint
    from forgevla_cli.jobs.init import init_checkpoint
    from forgevla_cli.models.backbones import parse_backbone
    from forgevla_cli.training.options import round_options

    path = out / f"init-pretrain-{pretrain}" / "global-0000.pt"
    if not path.exists():
        names = [n for n in (ROOT / "samples" / "instructions.txt").read_text().splitlines() if n.strip()]
        pre = round_options({"epochs": pretrain, "lr_encoder": 1e-3, "lr_decoder": 1e-3}) if pretrain else None
        ckpt = init_checkpoint(names, ROOT / "samples" / "seed", parse_backbone("compact"), pretrain=pre)
        save_checkpoint(path, ckpt)
    return path


def run_recipe(name: str, demo: Path, folder: Path, start: Path) -> dict[str, Any]:
    import shutil

    import torch

    torch.set_num_threads(1)
    from forgevla_cli.federated.checkpoint import (
        checkpoint_path,
        checkpoint_sha256,
        load_checkpoint,
    )
    from forgevla_cli.federated.options import aggregate_options
    from forgevla_cli.federated.update import save_update
    from forgevla_cli.jobs.aggregate import server_step
    from forgevla_cli.jobs.evaluate import EvalOptions, evaluate
    from forgevla_cli.jobs.local_round import load_carried, local_round, save_carried
    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.training.options import round_options
    from forgevla_cli.training.policy import action_error, concat_data, site_data

    r = {**BASE, **RECIPES[name]}
    t0 = time.perf_counter()
    glob = folder / "global"
    if not checkpoint_path(glob, 0).exists():
        glob.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(start, checkpoint_path(glob, 0))
    ckpt0 = load_checkpoint(checkpoint_path(glob, 0))
    data = {s: site_data(ckpt0, demo / "sites" / s / "triplets", policy_from_checkpoint(ckpt0)) for s in SITES}
    union = concat_data(list(data.values()))
    options = aggregate_options({"strategy": r["strategy"], "server_opt": r["server_opt"], "server_lr": r["server_lr"]})

    def union_error(path: Path) -> float:
        ck = load_checkpoint(path)
        return action_error(policy_from_checkpoint(ck), union, list(ck.instructions))

    rounds = [{"round": 0, "union_action_error": union_error(checkpoint_path(glob, 0))}]
    for e in range(r["rounds"]):
        path, nxt = checkpoint_path(glob, e), checkpoint_path(glob, e + 1)
        if not nxt.exists():
            ckpt, sha = load_checkpoint(path), checkpoint_sha256(path)
            files = []
            for c, site in enumerate(SITES):
                ro = round_options({"epochs": r["epochs"], "lr_encoder": r["lr"], "lr_decoder": r["lr"],
                                    "alpha_cp": r["alpha_cp"], "seed": 1000 * e + c})  # fmt: skip
                state = folder / f"{site}.optimizer.pt"
                carried = load_carried(state, e, site, ckpt.federation_origin(sha)) if r["carry"] else None
                update, _ = local_round(ckpt, sha, data[site], ro, site, None, None, carried)
                if carried is not None:
                    save_carried(folder / f"{site}.optimizer.pt", carried, e)
                file = folder / "updates" / f"{e:04d}" / f"{site}.pt"
                file.parent.mkdir(parents=True, exist_ok=True)
                file.unlink(missing_ok=True)
                save_update(file, update)
                files.append(file)
            server_step(path, ckpt, sha, files, options, skip_invalid=True)
        report = json.loads(nxt.with_suffix(".json").read_text())
        diag = {k: report.get(k) for k in ("norm_ratio", "mean_pairwise_cosine", "server_step_norm")}
        rounds.append({"round": e + 1, "union_action_error": union_error(nxt), **diag})
    final = checkpoint_path(glob, r["rounds"])
    ev = evaluate(str(final), EvalOptions("tabletop-reach", EVAL_TASKS, 5, 0, (1,)), 1)
    successes = sum(t["successes"] for t in ev["per_task"])
    result = {"recipe": name, "settings": r, "successes": successes, "rollouts": ev["episodes"],
              "success_rate": successes / ev["episodes"], "ci95": wilson(successes, ev["episodes"]),
              "rounds": rounds, "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip
    tmp = folder / "result.json.tmp"
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(folder / "result.json")
    return result


def table(results: list[dict[str, Any]], machine: str) -> str:
    lines = [
        f"{machine}. `python pipelines/experiments/recipe_sweep.py --demo DEMO --out OUT` on the triplets that",
        "`make demo` annotated with its classifier (3 sites x 12 episodes, 3 tasks each; the seed set's 30",
        "episodes cover all 10 tasks). One seed per recipe; the final model's success over 45 rollouts (5 per",
        "task, tasks 0-8) with its Wilson 95% interval; the union action error: the global model's normalised",
        "L1 on all the sites' samples, at round 0 and at the end.",
        "",
        "| Recipe | Rounds x epochs | Success (45) | 95% CI | Action error round 0 -> end | min over rounds | Wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        s = r["settings"]
        errs = [x["union_action_error"] for x in r["rounds"]]
        lo, hi = r["ci95"]
        lines.append(f"| {r['recipe']} | {s['rounds']} x {s['epochs']} | {r['successes']}/{r['rollouts']} "
                     f"({100 * r['success_rate']:.0f}%) | {100 * lo:.0f}-{100 * hi:.0f}% | {errs[0]:.3f} -> "
                     f"{errs[-1]:.3f} | {min(errs):.3f} | {r['wall_s']:.0f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> int:
    import platform

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demo", type=Path, required=True, help="A finished demo's output folder.")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default="", help="Comma-separated recipe numbers (1-based) to run.")
    ap.add_argument(
        "--write", type=Path, help="Also replace the recipe table in this RESULTS.md and copy results.json beside it."
    )
    a = ap.parse_args()
    for site in SITES:
        if not (a.demo / "sites" / site / "triplets" / "meta" / "info.json").is_file():
            print(f"{a.demo}: no annotated triplets of {site} (run the demo first)", file=sys.stderr)
            return 2
    a.out.mkdir(parents=True, exist_ok=True)
    names = list(RECIPES)
    if a.only:
        names = [names[int(i) - 1] for i in a.only.split(",")]
    starts = {p: init(a.out, p) for p in sorted({RECIPES[n].get("pretrain", 0) for n in names})}
    todo = []
    for i, name in enumerate(RECIPES):
        folder = a.out / f"recipe-{i + 1:02d}"
        if name in names and not (folder / "result.json").exists():
            todo.append((name, a.demo, folder, starts[RECIPES[name].get("pretrain", 0)]))
    with ProcessPoolExecutor(a.workers) as pool:
        for result in pool.map(run_recipe, *zip(*todo, strict=True)) if todo else []:
            done = f"{result['successes']}/{result['rollouts']}"
            print(f"{result['recipe']}: {done} ({result['wall_s']:.0f} s)", flush=True)
    results = [json.loads((a.out / f"recipe-{i + 1:02d}" / "result.json").read_text())
               for i in range(len(RECIPES)) if (a.out / f"recipe-{i + 1:02d}" / "result.json").exists()]  # fmt: skip
    (a.out / "results.json").write_text(json.dumps(results, indent=2))
    threads = "torch 1 thread per recipe (the warm starts: torch's default threads)"
    machine = f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} cores, {threads}"
    text = table(results, machine)
    (a.out / "RECIPES.md").write_text(text)
    print(text)
    if a.write is not None:
        doc = a.write.read_text()
        begin, end = doc.index(MARK_BEGIN) + len(MARK_BEGIN), doc.index(MARK_END)
        a.write.write_text(doc[:begin] + "\n" + text + doc[end:])
        (a.write.parent / "recipes.json").write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
