"""Benchmark: `forgevla simulate` and `forgevla evaluate expert` against the bare simulator.

For the same seeded episodes (tabletop-reach, expert lengths), in one run:
  bare (render every 2nd step) - env.reset, env.step and a 128x128 render at the camera rate (10 Hz):
                                 the floor of recording logs;
  bare (render every step)     - the same with a render per control step: the floor of evaluating a
                                 policy that needs a frame per action;
  simulate -j1 / -j2           - `forgevla simulate` (rollout + ROS2-mcap logs + labels), steps/s;
  evaluate expert -j1 / -j2    - `forgevla evaluate expert`: the expert reads privileged state, needs
                                 no frame, so none is rendered (compare with both floors).
Each command run builds its simulator(s) as the CLI does, so -j1 and -j2 pay the same start-up.
Per-worker ratios to the floors and the 2-worker speed-ups are printed. Not a test.

With ``--suite libero-goal``: LIBERO's simulator in its worker (``make setup-libero``) against the bare
loop in the LIBERO venv (pipelines/bench/libero_bare.py: the worker's own code stepped in-process), the
same random actions with both cameras rendered every step (what a policy that sees every frame needs);
then two workers driven at once (aggregate steps/s against one).

With ``--suite libero-goal --protocol``: a checkpoint's evaluation by LeRobot's protocol (hard resets,
init states, both cameras at the checkpoint's 64 x 64, rendered only when it looks: every 4th step)
through ``forgevla evaluate``'s job, against its floor: the same episodes' hard resets, settle steps,
physics steps (the actions the policy took, recorded) and exactly those renders, in the LIBERO venv
(the worker's own code in-process: no pipe, no policy). One environment per worker, several, and two
workers; the load (``uptime``) is printed beside each figure. An untrained checkpoint (seeded): every
episode runs to ``--steps``.

    python pipelines/bench/sim.py [--episodes 100] [--eval-episodes 300] [--repeats 2]
    python pipelines/bench/sim.py --suite libero-goal [--steps 300] [--repeats 3]
    python pipelines/bench/sim.py --suite libero-goal --protocol [--episodes 4] [--steps 300] [--envs 2] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

if __name__ == "__main__" and sys.argv[1:2] == ["--floor"]:  # the LIBERO venv's side: no forgevla job imports
    evaluate_job = simulate_job = render_rgb = get_suite = None  # type: ignore[assignment]
else:
    from forgevla_cli.jobs import evaluate as evaluate_job
    from forgevla_cli.jobs import simulate as simulate_job
    from forgevla_cli.sim.render import render_rgb
    from forgevla_cli.sim.suites import get_suite

SUITE = "tabletop-reach"


def bare(env, suite, episodes: list[tuple[int, int, int]], every: int) -> tuple[float, int]:
    """reset + step + render on the same schedule, zero actions, the expert's episode lengths."""
    steps = 0
    start = time.perf_counter()
    for task, seed, length in episodes:
        env.rng = np.random.default_rng(seed)
        env.target = task
        env.reset()
        for k in range(length):
            if k % every == 0:
                render_rgb(env.sim, suite.camera, suite.image_size, suite.image_size)
            env.step(np.zeros(7))
            steps += 1
    return time.perf_counter() - start, steps


def run_simulate(tmp: Path, n: int, workers: int, tag: str) -> tuple[float, int, list[tuple[int, int, int]]]:
    simulate_job._ENV = None  # as from the command line: the run builds its simulator(s)
    opts = simulate_job.SimulateOptions(SUITE, tuple(range(10)), n, tmp / f"sim-{tag}", seed=5)
    start = time.perf_counter()
    report = simulate_job.simulate(opts, workers=workers)
    elapsed = time.perf_counter() - start
    eps = [(e.task, e.seed, e.length) for e in report.episodes]
    return elapsed, sum(e.length for e in report.episodes), eps


def run_evaluate(n_per_task: int, workers: int) -> tuple[float, int]:
    evaluate_job._CACHE.clear()
    opts = evaluate_job.EvalOptions(SUITE, tuple(range(10)), n_per_task, seed=5, ks=(1,))
    start = time.perf_counter()
    report = evaluate_job.evaluate("expert", opts, workers=workers)
    return time.perf_counter() - start, int(report["steps"])


def libero_worker_run(task: int, steps: int, seed: int) -> tuple[float, int]:
    """The same steps through one worker (built and reset before the clock starts)."""
    from forgevla_cli.sim.libero.client import LiberoEnv

    actions = np.random.default_rng(seed).uniform(-0.3, 0.3, size=(steps, 7)).astype(np.float32)
    with LiberoEnv() as env:
        env.reset(task, 0)
        t0 = time.perf_counter()
        for a in actions:
            env.step(a, render=True)
        return time.perf_counter() - t0, steps


def libero_bench(steps: int, repeats: int) -> None:
    import json
    import subprocess
    import threading

    from forgevla_cli.sim.libero.client import libero_python, worker_env

    task = 7
    script = Path(__file__).with_name("libero_bare.py")
    print(f"# libero-goal worker benchmark, {time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} cores")
    rates: dict[str, list[float]] = {"bare": [], "worker": [], "two": []}
    for r in range(repeats):
        out = subprocess.run([str(libero_python()), str(script), str(task), str(steps), str(r)], env=worker_env(),
                             capture_output=True, text=True, check=True).stdout  # fmt: skip
        got = json.loads(out.strip().splitlines()[-1])
        rates["bare"].append(got["steps"] / got["seconds"])
        t, n = libero_worker_run(task, steps, r)
        rates["worker"].append(n / t)
        results: list[tuple[float, int]] = []

        def drive(seed: int, into: list[tuple[float, int]] = results) -> None:
            into.append(libero_worker_run(task, steps, seed))

        threads = [threading.Thread(target=drive, args=(s,)) for s in (r, r + 100)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        # both workers' steps over the longer one's span (each clock starts once its worker is reset)
        rates["two"].append(sum(n for _, n in results) / max(t for t, _ in results))
    m = {k: statistics.median(v) for k, v in rates.items()}
    print(f"\n| what (task {task}, {steps} steps, 2 cameras rendered every step) | steps/s | ratio |")
    print("|---|---|---|")
    print(f"| bare loop in the LIBERO venv | {m['bare']:.1f} | |")
    print(f"| one worker through the pipe | {m['worker']:.1f} | {m['worker'] / m['bare']:.2f} x bare |")
    print(f"| two workers at once (aggregate) | {m['two']:.1f} | {m['two'] / m['worker']:.2f} x one |")
    print(f"(medians of {repeats} repeats)")


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def floor_run(recorded: str, raw_resets: int = 0) -> None:
    """In the LIBERO venv: the recorded episodes' simulator work alone (the worker's Session in-process):
    per episode a hard reset to its init state and the settle steps, then its actions, rendering where
    the rollout rendered. With ``raw_resets``, first that many of LIBERO's own hard resets (its
    OffScreenRenderEnv unpatched: a new render context and a compile each time). Prints one JSON line."""
    import json

    from forgevla_cli.sim.libero.worker import Session

    data = np.load(recorded)
    meta = json.loads(str(data["meta"]))
    raw: list[float] = []
    if raw_resets:
        from libero.libero import benchmark
        from libero.libero.envs import OffScreenRenderEnv

        b = benchmark.get_benchmark_dict()["libero_goal"]()
        env = OffScreenRenderEnv(bddl_file_name=b.get_task_bddl_file_path(meta["task"]), camera_heights=meta["size"],
                                 camera_widths=meta["size"], camera_names=meta["cameras"], control_freq=20,
                                 hard_reset=True)  # fmt: skip
        init = b.get_task_init_states(meta["task"])
        for k in range(raw_resets):
            t = time.perf_counter()
            env.seed(k)
            env.reset()
            env.set_init_state(init[k])
            raw.append(time.perf_counter() - t)
        env.close()
    s = Session()
    t0 = time.perf_counter()
    s.make({"task": meta["task"], "camera_size": meta["size"], "cameras": meta["cameras"], "hard_reset": True}, {})
    steps, resets = 0, 0.0
    for e, k in enumerate(meta["init_states"]):
        t = time.perf_counter()
        s.reset({"init_state": k}, {})
        resets += time.perf_counter() - t
        actions, render = data[f"actions_{e}"], data[f"render_{e}"]
        for a, r in zip(actions, render, strict=True):
            s.step({"render": bool(r)}, {"action": a})
        steps += len(actions)
    seconds = time.perf_counter() - t0
    print(json.dumps({"seconds": seconds, "steps": steps, "reset_seconds": resets, "raw_resets": raw}))


def protocol_bench(episodes: int, steps: int, envs: int, repeats: int, task: int = 7) -> None:
    """A checkpoint's LIBERO evaluation (the job, as `forgevla evaluate` runs it) against its floor."""
    import json
    import subprocess
    from collections import defaultdict

    from forgevla_cli.federated.checkpoint import fresh_checkpoint, save_checkpoint
    from forgevla_cli.models.backbones import parse_backbone
    from forgevla_cli.models.policy import policy_config
    from forgevla_cli.sim.libero import client
    from forgevla_cli.sim.libero.client import CAMERAS, libero_python, worker_env
    from forgevla_cli.sim.libero.tasks import LIBERO_GOAL

    print(f"# libero-goal protocol benchmark, {time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()}, "
          f"{os.cpu_count()} cores; task {task}, {episodes} episodes of {steps} steps")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="forgevla-liberobench-") as tmp_name:
        tmp = Path(tmp_name)
        ckpt = tmp / "untrained.pt"
        config = policy_config(parse_backbone("compact"), 8, 7, list(CAMERAS), state_delta=True)
        norm = {"state_mean": [0.0] * 8, "state_std": [1.0] * 8, "action_mean": [0.0] * 7,
                "action_std": [0.5] * 6 + [1.0]}  # fmt: skip
        save_checkpoint(ckpt, fresh_checkpoint([i for _, i, _ in LIBERO_GOAL], config, norm, 0))
        states = tuple(range(episodes))

        # our rollout, one environment per worker, its actions and renders recorded for the floor
        recorded: dict[int, dict[str, list[object]]] = defaultdict(lambda: {"actions": [], "render": []})
        real_step_many = client.LiberoEnv.step_many

        def recording(self: object, actions: dict, render: dict) -> dict:  # type: ignore[type-arg]
            for slot, a in actions.items():
                recorded[slot]["actions"].append(np.asarray(a, np.float32))
                recorded[slot]["render"].append(bool(render[slot]))
            return real_step_many(self, actions, render)  # type: ignore[arg-type]

        lengths: list[int] = []

        def ours(k: int, workers: int, record: bool = False) -> tuple[float, int, str]:
            evaluate_job._CACHE.clear()
            opts = evaluate_job.EvalOptions("libero-goal", (task,), episodes, init_states=states, envs_per_worker=k,
                                            max_steps=steps)  # fmt: skip
            before = load()
            if record:
                client.LiberoEnv.step_many = recording  # type: ignore[method-assign]
            try:
                t0 = time.perf_counter()
                report = evaluate_job.evaluate(str(ckpt), opts, workers)
                elapsed = time.perf_counter() - t0
            finally:
                client.LiberoEnv.step_many = real_step_many  # type: ignore[method-assign]
            if record:
                lengths.extend(report["per_task"][0]["lengths"])
            return elapsed, int(report["steps"]), f"{before} -> {load()}"

        t1, n1, l1 = ours(1, 1, record=True)
        # one environment per worker: slot 0 ran the episodes in order
        floor_file = tmp / "floor.npz"
        arrays: dict[str, object] = {}
        acts, rend = recorded[0]["actions"], recorded[0]["render"]
        ends = np.cumsum([0, *lengths])
        for e in range(episodes):
            arrays[f"actions_{e}"] = np.stack(acts[ends[e] : ends[e + 1]])  # type: ignore[call-overload]
            arrays[f"render_{e}"] = np.asarray(rend[ends[e] : ends[e + 1]], bool)
        meta = {"task": task, "size": 64, "cameras": list(CAMERAS), "init_states": list(states)}
        np.savez(floor_file, meta=json.dumps(meta), **arrays)  # type: ignore[arg-type]
        renders = int(sum(rend))  # type: ignore[arg-type]
        floors: list[dict[str, object]] = []

        def floor(raw: int = 0) -> tuple[float, int, str]:
            before = load()
            out = subprocess.run([str(libero_python()), __file__, "--floor", str(floor_file), str(raw)],
                                 env=worker_env(), capture_output=True, text=True, check=True).stdout  # fmt: skip
            floors.append(json.loads(out.strip().splitlines()[-1]))
            return float(floors[-1]["seconds"]), n1, f"{before} -> {load()}"  # type: ignore[arg-type]

        # back-to-back runs, repeated: each ratio is one pair's (the machine's load moves between pairs)
        rows: dict[str, list[tuple[float, int, str]]] = defaultdict(list)
        for r in range(repeats):
            rows["floor"].append(floor(raw=3 if r == 0 else 0))
            rows["one"].append(ours(1, 1))
            rows["side"].append(ours(envs, 1))
            rows["two"].append(ours(envs, 2))
    del t1, l1
    labels = {
        "floor": "floor: hard resets + physics + those renders, LIBERO venv in-process",
        "one": "evaluate -j1, 1 env per worker",
        "side": f"evaluate -j1, {envs} envs per worker",
        "two": f"evaluate -j2, {envs} envs per worker",
    }
    print(f"\nper run: {n1} steps, {renders} renders of both cameras (64 x 64), {episodes} hard resets; "
          f"{repeats} rounds of back-to-back runs\n")  # fmt: skip
    print("| what | wall s (each round) | ms per step (median) | s per episode (median) | load before -> after |")
    print("|---|---|---|---|---|")
    for key, label in labels.items():
        ts = [t for t, _, _ in rows[key]]
        m = statistics.median(ts)
        loads = "; ".join(ld for _, _, ld in rows[key])
        print(f"| {label} | {', '.join(f'{t:.1f}' for t in ts)} | {m * 1000 / n1:.0f} | {m / episodes:.1f} | {loads} |")

    def pairs(a: str, b: str) -> str:
        rs = [x[0] / y[0] for x, y in zip(rows[a], rows[b], strict=True)]
        return f"{statistics.median(rs):.2f} ({min(rs):.2f}-{max(rs):.2f})"

    print(f"\nfloor / evaluate, 1 env per worker: {pairs('floor', 'one')}; {envs} envs per worker: "
          f"{pairs('floor', 'side')}; -j2 speed-up over -j1 ({envs} envs per worker): {pairs('side', 'two')} "
          "(medians of the rounds, range)")  # fmt: skip
    resets = [float(f["reset_seconds"]) / episodes for f in floors]  # type: ignore[arg-type]
    raw = ", ".join(f"{float(r):.2f}" for r in floors[0]["raw_resets"])  # type: ignore[attr-defined]
    ours_resets = ", ".join(f"{r:.2f}" for r in resets)
    print(
        f"hard reset + init state + 10 settle steps, per episode (floor runs): {ours_resets} s; "
        f"LIBERO's own hard reset + init state, unpatched: {raw} s"
    )


def main() -> None:
    if sys.argv[1:2] == ["--floor"]:
        floor_run(sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 0)
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--eval-episodes", type=int, default=300, help="evaluate runs ~3x faster (no frames)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--suite", default=SUITE, choices=[SUITE, "libero-goal"])
    ap.add_argument("--steps", type=int, default=300, help="libero-goal: steps per run (per episode with --protocol)")
    ap.add_argument("--protocol", action="store_true", help="libero-goal: a checkpoint's evaluation against its floor")
    ap.add_argument("--envs", type=int, default=4, help="libero-goal --protocol: environments per worker")
    args = ap.parse_args()
    if args.suite == "libero-goal" and args.protocol:
        protocol_bench(args.episodes, args.steps, args.envs, args.repeats)
        return
    if args.suite == "libero-goal":
        libero_bench(args.steps, args.repeats)
        return
    suite = get_suite(SUITE)
    env = suite.make_env()  # the floor's simulator, built once (warms numba and the render context)
    print(f"# sim benchmark, {time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} cores")
    rates: dict[str, list[float]] = {k: [] for k in ("bare2", "bare1", "sim1", "sim2", "eval1", "eval2")}
    with tempfile.TemporaryDirectory(prefix="forgevla-simbench-") as tmp_name:
        tmp = Path(tmp_name)
        for r in range(args.repeats):
            t, s, episodes = run_simulate(tmp, args.episodes, 1, f"1-{r}")
            rates["sim1"].append(s / t)
            t, s, _ = run_simulate(tmp, args.episodes, 2, f"2-{r}")
            rates["sim2"].append(s / t)
            t, s = bare(env, suite, episodes, suite.control_hz // suite.camera_hz)
            rates["bare2"].append(s / t)
            t, s = bare(env, suite, episodes, 1)
            rates["bare1"].append(s / t)
            t, s = run_evaluate(args.eval_episodes // 10, 1)
            rates["eval1"].append(s / t)
            t, s = run_evaluate(args.eval_episodes // 10, 2)
            rates["eval2"].append(s / t)
    m = {k: statistics.median(v) for k, v in rates.items()}
    print(f"bare step + render every 2nd step: {m['bare2']:.1f} steps/s; every step: {m['bare1']:.1f} steps/s")
    print(
        f"simulate -j1 {m['sim1']:.1f} steps/s ({m['sim1'] / m['bare2']:.2f}x bare)  "
        f"-j2 {m['sim2']:.1f} steps/s ({m['sim2'] / m['sim1']:.2f}x -j1)"
    )
    print(
        f"evaluate expert -j1 {m['eval1']:.1f} steps/s ({m['eval1'] / m['bare2']:.2f}x bare)  "
        f"-j2 {m['eval2']:.1f} steps/s ({m['eval2'] / m['eval1']:.2f}x -j1)"
    )
    print("\n| what | steps/s | ratio |")
    print("|---|---|---|")
    print(f"| bare, render every 2nd step | {m['bare2']:.1f} | |")
    print(f"| bare, render every step | {m['bare1']:.1f} | |")
    print(f"| simulate -j1 | {m['sim1']:.1f} | {m['sim1'] / m['bare2']:.2f} x bare (2nd step) |")
    print(f"| simulate -j2 | {m['sim2']:.1f} | {m['sim2'] / m['sim1']:.2f} x -j1 |")
    print(f"| evaluate expert -j1 | {m['eval1']:.1f} | {m['eval1'] / m['bare2']:.2f} x bare (2nd step) |")
    print(f"| evaluate expert -j2 | {m['eval2']:.1f} | {m['eval2'] / m['eval1']:.2f} x -j1 |")


if __name__ == "__main__":
    main()
