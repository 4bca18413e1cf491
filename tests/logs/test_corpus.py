"""Real logs written by ROS tooling (tests/logs/corpus, SOURCES.md there): each is read in full, with
per-topic counts and first/last times equal to an independent reader's (expected.json, written by
make_expected.py), or refused in one line."""

from __future__ import annotations

import json
import shutil
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from forgevla_cli.cli import main
from forgevla_cli.errors import LogError
from forgevla_cli.jobs.inspection import inspect_log
from forgevla_cli.logs.readers import LogFile, discover, open_message_log

CORPUS = Path(__file__).parent / "corpus"
EXPECTED: dict[str, dict[str, Any]] = json.loads((CORPUS / "expected.json").read_text())


def _log(key: str) -> LogFile:
    (log,) = discover([CORPUS / key])
    return log


def test_the_corpus_is_what_expected_json_describes() -> None:
    found = {log.path.relative_to(CORPUS).as_posix() for log in discover([CORPUS])}
    assert found == set(EXPECTED)
    assert len(found) >= 30
    for path in CORPUS.rglob("*"):
        if path.is_file() and path.stat().st_size < 200:
            assert not path.read_bytes().startswith(b"version https://git-lfs"), path


@pytest.mark.parametrize("key", sorted(EXPECTED))
def test_each_log_is_read_in_full_or_refused_in_one_line(key: str) -> None:
    want = EXPECTED[key]
    if "refused" in want:
        with pytest.raises(LogError) as err:
            inspect_log(_log(key))
        assert want["refused"] in str(err.value)
        assert "\n" not in str(err.value)
        return
    report = inspect_log(_log(key))
    counts = {t["name"]: t["count"] for t in report["topics"]}
    assert {k: v for k, v in counts.items() if v} == {k: v for k, v in want["counts"].items() if v}
    assert report["message_count"] == want["message_count"]
    assert (report["start_ns"], report["end_ns"]) == (want["start_ns"], want["end_ns"])
    for topic in report["topics"]:  # what the log declares agrees with what was read
        assert topic["declared"] == topic["count"], topic


BAD_DEFINITIONS = {"rosbag2/sqlite3/talker": {"/rosout"}}
"""Topics whose definition, as the log stores it, does not fit their data (talker's rcl_interfaces/Log
definition is cut to its first field): their messages cannot decode, and inspect says so."""


@pytest.mark.parametrize("key", sorted(k for k, v in EXPECTED.items() if "refused" not in v))
def test_every_decodable_topic_decodes(key: str) -> None:
    """The first message of each topic whose type is usable deserialises (message-compressed bags are
    decompressed, early type names resolve); those of BAD_DEFINITIONS do not, and inspect names them."""
    with ExitStack() as stack:
        reader = open_message_log(_log(key), stack)
        decodable = [t for t, info in reader.topics.items() if not info.problem and info.count]
        firsts: dict[str, bytes] = {}
        for topic, _ns, raw in reader.raw_messages(decodable):
            firsts.setdefault(topic, raw)
        assert set(firsts) == set(decodable)
        bad = BAD_DEFINITIONS.get(key, set())
        for topic, raw in firsts.items():
            if topic in bad:
                with pytest.raises(Exception, match="size mismatch"):
                    reader.deserialize(topic, raw)
            else:
                assert reader.deserialize(topic, raw) is not None
    report = inspect_log(_log(key))
    flagged = {t["name"] for t in report["topics"] if "first message does not decode" in t.get("problem", "")}
    assert flagged == bad


def test_undecodable_topics_are_named_and_the_rest_is_read() -> None:
    """rosbag2's Jazzy bag with service events: the two service-event topics (an .srv definition that
    rosbags cannot parse) are listed, counted and named in warnings; the plain topics decode."""
    report = inspect_log(_log("rosbag2/mcap/bag_with_topics_and_service_events"))
    by_name = {t["name"]: t for t in report["topics"]}
    for name in ("/test_service1/_service_event", "/test_service2/_service_event"):
        assert by_name[name]["count"] == 4
        assert "cannot be parsed" in by_name[name]["problem"]
        assert any(name in w for w in report["warnings"])
    assert "problem" not in by_name["/test_topic1"]


def test_qos_differing_from_metadata_still_reads_every_message() -> None:
    """rosbag2's talker: the QoS metadata.yaml records differs from the storage's; every message is read."""
    for storage in ("sqlite3", "mcap"):
        report = inspect_log(_log(f"rosbag2/{storage}/talker"))
        assert {t["name"]: t["count"] for t in report["topics"]}["/topic"] == 10


def test_rgba_png_frames_are_stored_as_rgb() -> None:
    """ros_numpy's bag holds an RGBA PNG CompressedImage: it is converted, so that the stored frame
    decodes to the 3 channels the dataset declares."""
    import cv2
    import numpy as np

    from forgevla_cli.logs.messages import COMPRESSED_IMAGE, ImagePreparer, stored_as_rgb

    with ExitStack() as stack:
        reader = open_message_log(_log("ros_numpy/test.bag"), stack)
        ((_, _, raw),) = list(reader.raw_messages(["/compressedimage"]))
        msg = reader.deserialize("/compressedimage", raw)
    data = bytes(msg.data)
    assert data[25] == 6 and not stored_as_rgb(data, "png")  # colour type 6: RGBA
    enc = ImagePreparer(COMPRESSED_IMAGE, None, False)(msg)
    assert enc.codec == "png" and stored_as_rgb(enc.data, "png")
    decoded = cv2.imdecode(np.frombuffer(enc.data, np.uint8), cv2.IMREAD_UNCHANGED)
    original = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.shape == (enc.height, enc.width, 3)
    assert np.array_equal(decoded, original[:, :, :3])  # lossless: the colour planes as they were


def test_inspect_cli_over_the_whole_corpus() -> None:
    refused = [k for k, v in EXPECTED.items() if "refused" in v]
    result = CliRunner().invoke(main, ["inspect", str(CORPUS), "--json"])
    assert result.exit_code == 1
    reports = json.loads(result.stdout)
    assert len(reports) == len(EXPECTED) - len(refused)
    errors = [line for line in result.stderr.splitlines() if line.startswith("ERROR: ")]
    assert len(errors) == len(refused)
    assert "Traceback" not in result.stderr


def test_debug_shows_the_traceback_of_an_inspect_error() -> None:
    bad = str(CORPUS / "rosbag2/sqlite3/wrong_rmw_test")
    plain = CliRunner().invoke(main, ["inspect", bad])
    assert plain.exit_code == 1 and "Traceback" not in plain.stderr
    debug = CliRunner().invoke(main, ["--debug", "inspect", bad])
    assert debug.exit_code == 1
    assert "Traceback" in debug.stderr and "ReaderError" in debug.stderr
    assert debug.stderr.rstrip().splitlines()[-1].startswith("ERROR: ")


def test_a_bag_without_messages_is_a_summary() -> None:
    for key in ("rosbag.js/no-messages.bag", "rosbag2/sqlite3/empty_bag"):
        result = CliRunner().invoke(main, ["inspect", str(CORPUS / key)])
        assert result.exit_code == 0, result.stderr
        assert "0 messages" in result.stdout


def test_a_split_bag_missing_a_file_is_refused(tmp_path: Path) -> None:
    bag = shutil.copytree(CORPUS / "rosbag2/mcap/wbag", tmp_path / "wbag")
    (bag / "wbag_2.mcap").unlink()
    with pytest.raises(LogError, match="missing"):
        inspect_log(LogFile(bag, "ros2-mcap"))


def _declare(bag: Path, topic: str, count: int) -> None:
    import yaml

    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    for entry in meta["rosbag2_bagfile_information"]["topics_with_message_count"]:
        if entry["topic_metadata"]["name"] == topic:
            entry["message_count"] = count
    meta_path.write_text(yaml.safe_dump(meta))


def test_counts_that_differ_from_metadata_are_an_error_or_a_warning(tmp_path: Path) -> None:
    bag = shutil.copytree(CORPUS / "rosbag2/sqlite3/talker", tmp_path / "talker")
    _declare(bag, "/topic", 12)
    log = LogFile(bag, "ros2-sqlite3")
    with pytest.raises(LogError, match=r"/topic: 10 messages read, 12 declared"):
        inspect_log(log)
    report = inspect_log(log, keep_going=True)
    assert any("/topic: 10 messages read, 12 declared" in w for w in report["warnings"])
    result = CliRunner().invoke(main, ["inspect", str(bag), "--keep-going"])
    assert result.exit_code == 0
    assert "10 (declared 12)" in result.stdout
    assert "WARNING: " in result.stderr and "12 declared" in result.stderr


@pytest.mark.parametrize(
    "key", ["rosbag.js/example-lz4.bag", "rosbag2/bare/only_topics.mcap", "rosbag2/sqlite3/convert_a"]
)
def test_truncated_real_logs_are_refused_in_one_line(tmp_path: Path, key: str) -> None:
    """A real log cut in half (an interrupted copy): one line, never a partial read."""
    source = CORPUS / key
    if source.is_dir():
        target = shutil.copytree(source, tmp_path / source.name)
        storage = next(p for p in target.iterdir() if p.suffix in (".db3", ".mcap"))
        storage.write_bytes(storage.read_bytes()[: storage.stat().st_size // 2])
    else:
        target = tmp_path / source.name
        target.write_bytes(source.read_bytes()[: source.stat().st_size // 2])
    (log,) = discover([target])
    with pytest.raises(LogError) as err:
        inspect_log(log)
    assert "\n" not in str(err.value) and str(target) in str(err.value)


def test_a_split_bag_with_a_short_file_is_an_error(tmp_path: Path) -> None:
    """One file of a split bag swapped for another (a partial copy): the per-topic counts no longer
    match metadata.yaml, and the bag is refused, not read short (with --keep-going: one warning each)."""
    bag = shutil.copytree(CORPUS / "rosbag2/mcap/wbag", tmp_path / "wbag")
    shutil.copy(bag / "wbag_4.mcap", bag / "wbag_2.mcap")
    with pytest.raises(LogError, match=r"messages read differ from what the log declares: AAA: \d+ messages read"):
        inspect_log(LogFile(bag, "ros2-mcap"))
    report = inspect_log(LogFile(bag, "ros2-mcap"), keep_going=True)
    differ = [t for t in report["topics"] if t["count"] != t["declared"]]
    assert any(t["count"] < t["declared"] for t in differ)
    assert len(report["warnings"]) == len(differ)
