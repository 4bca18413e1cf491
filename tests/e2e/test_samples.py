"""The bundled samples are what ``samples/make_samples.py`` says they are and what the demo relies on: a seed set
small beside the sites' data (as in the paper), each site in its own log format holding only its own tasks,
labels for every log and no instruction in any log."""

from __future__ import annotations

import importlib.util
import json
from collections import Counter
from pathlib import Path
from types import ModuleType

from forgevla_cli.dataset.reader import open_dataset

SAMPLES = Path(__file__).resolve().parents[2] / "samples"
LOG_FILES = {"ros1": "*.bag", "ros2-sqlite3": "*/*.db3", "ros2-mcap": "*/*.mcap"}


def make_samples() -> ModuleType:
    """The generator script as a module (its constants are the samples' specification)."""
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_seed_set_holds_each_task_as_often_as_the_script_says() -> None:
    spec = make_samples()
    instructions = (SAMPLES / "instructions.txt").read_text().splitlines()
    assert len(instructions) == 10 == len(set(instructions))
    seed = open_dataset(SAMPLES / "seed")
    assert Counter(r["task"] for r in seed.rows) == {i: spec.SEED_EPISODES_PER_TASK for i in instructions}


def test_each_site_holds_its_own_tasks_in_its_own_format_and_much_more_than_the_seed_set() -> None:
    spec = make_samples()
    instructions = (SAMPLES / "instructions.txt").read_text().splitlines()
    site_episodes = 0
    for site, (fmt, tasks, _) in spec.SITES.items():
        folder = SAMPLES / "sites" / site
        labels = json.loads((folder / "labels.json").read_text())
        assert labels["format"] == fmt and labels["suite"] == spec.SUITE
        logs = sorted(folder.joinpath("logs").glob(LOG_FILES[fmt]))
        assert len(logs) == len(labels["episodes"]) == spec.EPISODES_PER_SITE, site
        assert all(e["expert_success"] for e in labels["episodes"]), site
        per_task = Counter(e["task"] for e in labels["episodes"])
        assert set(per_task) == set(tasks) and len(set(per_task.values())) == 1, (site, per_task)
        for log in logs:  # the sites' logs carry no instruction: the server's classifier must find it
            data = log.read_bytes()
            assert not any(i.encode() in data for i in instructions), log
        assert (folder / "forgevla.toml").read_text().startswith("# forgevla settings for this site")
        site_episodes += len(logs)
    seed_episodes = len(open_dataset(SAMPLES / "seed"))
    assert site_episodes >= 5 * seed_episodes, (site_episodes, seed_episodes)
    assert {t for _, tasks, _ in spec.SITES.values() for t in tasks} == set(range(9))  # task 9: seed set only
