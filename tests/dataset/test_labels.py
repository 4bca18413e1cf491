"""Labels and instruction-list files, and the [annotate] table of forgevla.toml."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from forgevla_cli.config import load_config
from forgevla_cli.dataset.labels import label_of, load_labels, read_instructions
from forgevla_cli.errors import ConfigError, UsageError


def test_both_label_layouts_match_logs_by_name(tmp_path: Path) -> None:
    sim = tmp_path / "labels.json"
    sim.write_text(json.dumps({"episodes": [{"log": "a/episode_1.bag", "instruction": "x"}]}))
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"bag_2": "y"}))
    assert load_labels(sim) == {"episode_1.bag": "x"}
    assert label_of("/data/logs/episode_1.bag", load_labels(sim)) == "x"
    assert label_of("/data/logs/bag_2/bag_2_0.mcap", load_labels(plain)) == "y"  # a ROS2 bag folder
    assert label_of("/data/other.bag", load_labels(plain)) is None
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"episodes": [{"log": "a"}]}))
    with pytest.raises(UsageError, match="no 'instruction'"):
        load_labels(bad)


def test_instruction_lists(tmp_path: Path) -> None:
    path = tmp_path / "i.txt"
    path.write_text("# the tasks\ntouch red\n\n touch blue \n")
    assert read_instructions(path) == ["touch red", "touch blue"]
    path.write_text("a\nb\na\n")
    with pytest.raises(UsageError, match="listed twice"):
        read_instructions(path)


def test_annotate_table_paths_are_relative_to_the_file(tmp_path: Path) -> None:
    (tmp_path / "forgevla.toml").write_text('[annotate]\nclassifier = "../server/c.pt"\nmin_confidence = 0.7\n')
    config = load_config(tmp_path)
    assert config.get("annotate", "classifier") == tmp_path / "../server/c.pt"
    assert config.get("annotate", "min_confidence") == 0.7
    assert config.get("annotate", "batch_size") is None
    (tmp_path / "forgevla.toml").write_text("[annotate]\nmin_confidence = 2\n")
    with pytest.raises(ConfigError, match="between 0 and 1"):
        load_config(tmp_path)
    (tmp_path / "forgevla.toml").write_text("[annotate]\nclassifer = 'x'\n")
    with pytest.raises(ConfigError, match="unknown key 'classifer'"):
        load_config(tmp_path)
