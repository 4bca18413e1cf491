"""Make the bundled samples from the ``tabletop-reach`` suite (deterministic; rerun to rebuild them).

    python samples/make_samples.py [--force]

Writes:
  samples/instructions.txt            the suite's instruction list (one per line, task order)
  samples/seed/                       the public seed set: an annotated dataset, 1 episode per task
  samples/sites/site-{a,b,c}/logs/    three site archives, each in another log format and each holding
                                      only 3 of the tasks (the paper's non-i.i.d. split) but 10 episodes
                                      of each: the sites together hold 9 times the seed set, as in the
                                      paper, where the server's public set is small beside the sites'
                                      data; no instruction is written in any log
  samples/sites/*/labels.json         each episode's true task, for measuring annotation accuracy only
  samples/sites/*/forgevla.toml       a site's settings; samples/server/forgevla.toml the server's
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forgevla_cli.jobs.simulate import SimulateOptions, sim_ingest_options, simulate
from forgevla_cli.sim.suites import get_suite

HERE = Path(__file__).resolve().parent
SUITE = "tabletop-reach"
SITES = {
    "site-a": ("ros1", (0, 1, 2), 11),
    "site-b": ("ros2-sqlite3", (3, 4, 5), 12),
    "site-c": ("ros2-mcap", (6, 7, 8), 13),
}
EPISODES_PER_SITE = 30
SEED_EPISODES_PER_TASK = 1


def _toml_list(values: tuple[str, ...]) -> str:
    return "[" + ", ".join(f'"{v}"' for v in values) + "]"


def site_toml() -> str:
    o = sim_ingest_options(SUITE)
    return (
        "# forgevla settings for this site; commands run in this folder read them (flags win)\n"
        "[ingest]\n"
        f"cameras = {_toml_list(o.cameras)}   # TOPIC:NAME, the first is the time reference\n"
        f"actions = {_toml_list(o.actions)}\n"
        f"states = {_toml_list(o.states)}   # joint positions, then the end-effector pose\n"
        f"rate = {o.rate:g}   # one sample per control step; each takes the latest camera frame\n"
    )


SERVER_TOML = """\
# forgevla settings for the server; commands run in this folder read them (flags win).
# The public seed set (../seed) is already a dataset; public seed *logs* would be ingested with:
[ingest]
cameras = ["/camera/taskview/image_raw/compressed:taskview"]
actions = ["/action"]
states = ["/joint_states:position", "/eef_pose"]
rate = 20
"""


def main() -> None:
    """Rebuild every sample from fixed seeds (the episodes are the same bytes on every run)."""
    targets = [HERE / "sites", HERE / "seed", HERE / "server", HERE / "instructions.txt"]
    if any(t.exists() for t in targets):
        if "--force" not in sys.argv:
            raise SystemExit("samples exist; pass --force to rebuild them")
        for t in targets:
            shutil.rmtree(t) if t.is_dir() else t.unlink(missing_ok=True)
    suite = get_suite(SUITE)
    (HERE / "instructions.txt").write_text("".join(t.instruction + "\n" for t in suite.tasks))
    workers = 2
    seed = simulate(
        SimulateOptions(
            SUITE,
            tuple(t.index for t in suite.tasks),
            SEED_EPISODES_PER_TASK * len(suite.tasks),
            HERE / "seed",
            annotated=True,
            seed=1,
        ),
        workers=workers,
    )
    print(f"seed set: {seed.to_dict()['episodes_written']} episodes")
    for site, (fmt, tasks, seed_value) in SITES.items():
        folder = HERE / "sites" / site
        report = simulate(
            SimulateOptions(SUITE, tasks, EPISODES_PER_SITE, folder / "logs", fmt=fmt, seed=seed_value), workers=workers
        )
        (folder / "logs" / "labels.json").replace(folder / "labels.json")
        (folder / "forgevla.toml").write_text(site_toml())
        print(f"{site}: {report.to_dict()['episodes_written']} {fmt} logs, tasks {tasks}")
    (HERE / "server").mkdir()
    (HERE / "server" / "forgevla.toml").write_text(SERVER_TOML)


if __name__ == "__main__":
    main()
