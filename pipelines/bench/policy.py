"""Benchmark: is the compact VLA policy learnable on this machine? Central training, then rollouts.

For each suite (`tabletop-reach`, and `tabletop-goal` with --suite):
  data      - 20 expert demonstrations per task (`forgevla simulate --annotated`, seed 7), generated once;
  train     - `forgevla init` on them, then the same training function as `forgevla local-round`
              (task loss + contrastive planning loss against the init bank), central, for --epochs;
              train samples/s; the offline action error on 2 held-out demonstrations per task;
  rollouts  - `forgevla evaluate` of the trained checkpoint: success rate and Pass@K per task;
  speed     - local-round samples/s (read nothing, train) versus a bare forward+backward+step of the same
              model on the same pre-loaded tensors, back to back (the floor).
Not a test.

    python pipelines/bench/policy.py [--suite tabletop-reach] [--epochs 30] [--episodes-per-task 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from benchutil import forgevla


def make_data(work: Path, suite: str, tasks: int) -> None:
    work.mkdir(parents=True, exist_ok=True)
    if not (work / "demos" / "meta" / "episodes.parquet").exists():
        forgevla("simulate", "--suite", suite, "--episodes", str(20 * tasks), "--seed", "7", "--annotated",
                 "--out", "demos", cwd=work)  # fmt: skip
    if not (work / "held-out" / "meta" / "episodes.parquet").exists():
        forgevla("simulate", "--suite", suite, "--episodes", str(2 * tasks), "--seed", "5000", "--annotated",
                 "--out", "held-out", cwd=work)  # fmt: skip


def speed_pairs(ckpt: dict, data: object, instructions: list[str], pairs: int, steps: int) -> list[tuple[float, float]]:
    """(bare forward+backward+step samples/s, train_round samples/s) on the same samples, same batch."""
    import numpy as np
    import torch

    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.training.policy import RoundOptions, batch, train_round

    out = []
    opts = RoundOptions(epochs=1, max_steps=steps, batch_size=32, alpha_cp=0.2)
    for _ in range(pairs):
        model = policy_from_checkpoint(ckpt)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=0.0)
        rng = np.random.default_rng(0)
        pre = []
        for _ in range(steps):
            idx = rng.choice(len(data), 32, replace=False)  # type: ignore[arg-type]
            images, states, text = batch(data, idx, instructions)  # type: ignore[arg-type]
            pre.append((images, states, text, torch.from_numpy(data.actions[idx])))  # type: ignore[attr-defined]
        model.train()
        start = time.perf_counter()
        for images, states, text, target in pre:
            pred, _ = model(images, states, text)
            loss = (pred - target).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        bare = steps * 32 / (time.perf_counter() - start)
        model = policy_from_checkpoint(ckpt)
        _, timing = train_round(model, data, instructions, ckpt.bank, opts)  # type: ignore[arg-type]
        out.append((bare, timing["samples_per_s"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", default="tabletop-reach")
    ap.add_argument("--work", type=Path, help="default build/bench/policy-SUITE")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--lr", type=float, default=1e-3, help="encoder learning rate (central)")
    ap.add_argument("--lr-decoder", type=float, help="decoder learning rate [default: --lr]")
    ap.add_argument("--warmup", type=int, default=200, help="warmup steps")
    ap.add_argument("--tag", default="central", help="name of the trained checkpoint")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--alpha-cp", type=float, default=0.2)
    ap.add_argument("--episodes-per-task", type=int, default=5, help="rollouts per task")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--speed-only", action="store_true")
    args = ap.parse_args()

    import torch

    from forgevla_cli.federated.checkpoint import load_checkpoint, save_checkpoint
    from forgevla_cli.jobs.evaluate import EvalOptions, evaluate
    from forgevla_cli.jobs.init import init_checkpoint
    from forgevla_cli.models.backbones import parse_backbone
    from forgevla_cli.models.policy import policy_from_checkpoint, stored_params
    from forgevla_cli.sim.suites import get_suite
    from forgevla_cli.training.policy import RoundOptions, action_error, site_data, train_round

    torch.set_num_threads(2)
    suite = get_suite(args.suite)
    work = (args.work or Path(f"build/bench/policy-{args.suite}")).resolve()
    machine = f"{platform.machine()} {platform.processor() or ''}".strip()
    print(f"# {args.suite}; {machine}, {os.cpu_count()} cores, torch {torch.__version__}, 2 threads", flush=True)
    make_data(work, args.suite, len(suite.tasks))
    instructions = [t.instruction for t in suite.tasks]
    init = work / "global-0000.pt"
    if not init.exists():
        save_checkpoint(init, init_checkpoint(instructions, work / "demos", parse_backbone("compact")))
    ckpt = load_checkpoint(init)
    model = policy_from_checkpoint(ckpt)
    data = site_data(ckpt, work / "demos", model)
    held = site_data(ckpt, work / "held-out", model)
    print(f"demos: {data.episodes} episodes, {len(data)} samples; held-out {held.episodes} episodes", flush=True)
    if not args.speed_only:
        opts = RoundOptions(epochs=args.epochs, batch_size=args.batch_size, lr_encoder=args.lr,
                            lr_decoder=args.lr_decoder or args.lr, warmup_steps=args.warmup,
                            alpha_cp=args.alpha_cp)  # fmt: skip
        last = [0.0]

        def progress(step: int, total: int, loss: float) -> None:
            if time.perf_counter() - last[0] > 60:
                last[0] = time.perf_counter()
                print(f"  step {step}/{total} loss {loss:.4f}", flush=True)

        metrics, timing = train_round(model, data, instructions, ckpt.bank, opts, progress)
        trained = replace(ckpt, params=stored_params(model))
        out = work / f"{args.tag}.pt"
        out.unlink(missing_ok=True)
        save_checkpoint(out, trained)
        row = {
            "epochs": args.epochs,
            "steps": metrics["steps"],
            "train_min": timing["wall_s"] / 60,
            "train_samples_per_s": timing["samples_per_s"],
            "final_loss": metrics["loss"],
            "action_error_train": action_error(model, data, instructions),
            "action_error_held_out": action_error(model, held, instructions),
        }
        print(json.dumps(row), flush=True)
        tasks = tuple(range(len(suite.tasks)))
        report = evaluate(str(out), EvalOptions(args.suite, tasks, args.episodes_per_task), workers=2)
        per_task = {t["task"]: t["success_rate"] for t in report["per_task"]}
        print(json.dumps({"success_rate": report["success_rate"], "pass_at_k": report["pass_at_k"],
                          "per_task": per_task}), flush=True)  # fmt: skip
    pairs = speed_pairs(ckpt, data, instructions, args.pairs, 40)
    ratios = [ours / bare for bare, ours in pairs]
    print(f"local-round speed: bare fwd+bwd {statistics.median(b for b, _ in pairs):.0f} samples/s, train_round "
          f"{statistics.median(o for _, o in pairs):.0f} samples/s, ratio {statistics.median(ratios):.2f} "
          f"({min(ratios):.2f}-{max(ratios):.2f})")  # fmt: skip


if __name__ == "__main__":
    main()
