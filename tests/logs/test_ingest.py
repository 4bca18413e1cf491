"""Ingest through the library: every format, exact alignment, drops, splitting, resume, parallelism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forgevla_cli.dataset import open_dataset
from forgevla_cli.jobs.ingest import ingest
from forgevla_cli.logs.episode import ExtractOptions
from tests.conftest import ALL_STORAGES, CAMERA, T0, write_basic_log

MS = 1_000_000


def _opts(**kw: object) -> ExtractOptions:
    return ExtractOptions(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("storage", ALL_STORAGES)
def test_every_format_ingests_the_same_episode(tmp_path: Path, storage: str) -> None:
    log = write_basic_log(
        tmp_path / f"log{'.bag' if storage == 'ros1' else '.mcap' if 'mcap-' in storage else ''}",
        storage,
        frames=12,
        joint_period_ms=30,
        action_offset_ms=30,
    )
    report = ingest([log], tmp_path / "out", _opts())
    assert report.to_dict()["files_ok"] == 1
    ds = open_dataset(tmp_path / "out")
    (ep,) = list(ds.episodes())
    stamps_ms = (ep.timestamps - T0) // MS
    # frame 0 has no action yet (first action at 30 ms): dropped, not filled from the future
    assert stamps_ms.tolist() == [k * 100 for k in range(1, 12)]
    assert ep.actions[:, 0].tolist() == [float(t - 70) for t in stamps_ms]
    assert np.all(ep.actions[:, 0] <= stamps_ms)
    assert ep.states is not None
    assert ep.states[:, 0].tolist() == [float(t // 30 * 30) for t in stamps_ms]
    assert ep.states.shape == (11, 2)
    assert ep.source == str(log)
    frames = ep.images["camera_front"]
    assert frames.shape == (11, 32, 32, 3)
    assert [round(f.mean()) for f in frames] == [k * 10 for k in range(1, 12)]
    assert report.files[0].dropped == {"/action: no message yet": 1}


def test_max_age_drops_are_counted(tmp_path: Path) -> None:
    log = write_basic_log(tmp_path / "a.bag", "ros1", frames=20, action_period_ms=500)
    report = ingest([log], tmp_path / "out", _opts(max_age=0.2))
    ds = open_dataset(tmp_path / "out")
    ep = ds.episode(0)
    kept = ((ep.timestamps - T0) // MS).tolist()
    assert kept == [t for t in range(0, 2000, 100) if t % 500 <= 200]
    assert report.files[0].dropped == {"/action: older than 0.2 s": 8}
    assert ep.actions[:, 0].tolist() == [float(t // 500 * 500) for t in kept]


def test_rate_grid_samples_latest_frames(tmp_path: Path) -> None:
    log = write_basic_log(tmp_path / "a.bag", "ros1", frames=10, action_period_ms=100)
    ingest([log], tmp_path / "out", _opts(rate=4.0))
    ep = open_dataset(tmp_path / "out").episode(0)
    stamps_ms = ((ep.timestamps - T0) // MS).tolist()
    assert stamps_ms == [0, 250, 500, 750]
    assert [round(f.mean()) for f in ep.images["camera_front"]] == [0, 20, 50, 70]
    assert open_dataset(tmp_path / "out").fps == 4.0


def test_split_gap_makes_episodes(tmp_path: Path) -> None:
    log = write_basic_log(tmp_path / "a.bag", "ros1", frames=20, gaps={10: 3000})
    ingest([log], tmp_path / "out", _opts(split_gap=1.0))
    ds = open_dataset(tmp_path / "out")
    assert [r["length"] for r in ds.rows] == [10, 10]
    assert [r["segment"] for r in ds.rows] == ["0", "1"]
    ingest([log], tmp_path / "one", _opts())
    assert len(open_dataset(tmp_path / "one")) == 1


def test_time_source_header_or_log(tmp_path: Path) -> None:
    from forgevla_cli.logs.writers import open_log_writer
    from tests.conftest import jpeg

    path = tmp_path / "t.bag"
    with open_log_writer(path, "ros1") as w:
        for k in range(5):
            stamp = T0 + k * 100 * MS
            w.write(CAMERA, stamp + 50 * MS, w.compressed_image(stamp, jpeg(k * 10)))
            w.write("/action", stamp + 50 * MS, w.float_array([k]))
    ingest([path], tmp_path / "h", _opts())
    ingest([path], tmp_path / "l", _opts(time="log"))
    h = open_dataset(tmp_path / "h").episode(0)
    lt = open_dataset(tmp_path / "l").episode(0)
    # camera on header stamps; the header-less action on log time (50 ms late): frame 0 has no action yet
    assert ((h.timestamps - T0) // MS).tolist() == [100, 200, 300, 400]
    assert h.actions[:, 0].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert ((lt.timestamps - T0) // MS).tolist() == [50, 150, 250, 350, 450]


def test_resume_skips_committed_logs(tmp_path: Path) -> None:
    logs = [
        write_basic_log(tmp_path / "in" / f"{i}.bag", "ros1", frames=5)
        for i in range(3)
        if (tmp_path / "in").mkdir(exist_ok=True) is None
    ]
    out = tmp_path / "out"
    first = ingest([logs[0]], out, _opts())
    assert [f.status for f in first.files] == ["ok"]
    before = (out / "meta/episodes/chunk-000/file-000.parquet").read_bytes()
    again = ingest([tmp_path / "in"], out, _opts())
    assert [f.status for f in again.files] == ["skipped", "ok", "ok"]
    ds = open_dataset(out)
    assert [r["source"] for r in ds.rows] == [str(p) for p in logs]
    assert before != (out / "meta/episodes/chunk-000/file-000.parquet").read_bytes()
    third = ingest([tmp_path / "in"], out, _opts())
    assert [f.status for f in third.files] == ["skipped"] * 3
    assert len(open_dataset(out)) == 3


def test_other_options_into_the_same_dataset_are_refused(tmp_path: Path) -> None:
    from forgevla_cli.errors import DatasetError

    log = write_basic_log(tmp_path / "a.bag", "ros1", frames=5)
    ingest([log], tmp_path / "out", _opts())
    with pytest.raises(DatasetError, match="other ingest options"):
        ingest([log], tmp_path / "out", _opts(image_size=(16, 16)))


def test_parallel_equals_serial(tmp_path: Path) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    for i, storage in enumerate(["ros1", "ros2-mcap", "ros2-sqlite3", "mcap-ros1", "ros1", "ros2-mcap"]):
        suffix = ".bag" if storage == "ros1" else ".mcap" if storage.startswith("mcap") else ""
        write_basic_log(folder / f"{i}{suffix}", storage, frames=6 + i)
    ingest([folder], tmp_path / "serial", _opts(), workers=1)
    ingest([folder], tmp_path / "parallel", _opts(), workers=2)
    for rel in ["meta/episodes/chunk-000/file-000.parquet", "meta/info.json"]:
        assert (tmp_path / "serial" / rel).read_bytes() == (tmp_path / "parallel" / rel).read_bytes()
    s, p = open_dataset(tmp_path / "serial"), open_dataset(tmp_path / "parallel")
    for a, b in zip(s.episodes(), p.episodes(), strict=True):
        assert a.encoded_images == b.encoded_images
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.timestamps, b.timestamps)


def test_resize_and_rotate(tmp_path: Path) -> None:
    log = write_basic_log(tmp_path / "a.bag", "ros1", frames=3)
    ingest([log], tmp_path / "out", _opts(image_size=(16, 8)))
    ds = open_dataset(tmp_path / "out")
    assert ds.info["cameras"]["camera_front"] == {"height": 8, "width": 16, "codec": "jpeg"}
    assert ds.episode(0).images["camera_front"].shape == (3, 8, 16, 3)


def test_interrupt_keeps_committed_work_and_resume_completes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from forgevla_cli.dataset.writer import DatasetWriter

    folder = tmp_path / "in"
    folder.mkdir()
    for i in range(4):
        write_basic_log(folder / f"{i}.bag", "ros1", frames=5 + i)
    ingest([folder], tmp_path / "clean", _opts())
    monkeypatch.setattr("forgevla_cli.jobs.ingest.GROUP_COMMIT_S", 0.0)  # one commit per log
    real = DatasetWriter.commit_many
    calls = {"n": 0}

    def interrupted(self: DatasetWriter, batch: list) -> list:  # type: ignore[type-arg]
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # Ctrl-C while the third log is being committed
        return real(self, batch)

    monkeypatch.setattr(DatasetWriter, "commit_many", interrupted)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        ingest([folder], out, _opts())
    monkeypatch.setattr(DatasetWriter, "commit_many", real)
    ds = open_dataset(out)
    assert [r["source"] for r in ds.rows] == [str(folder / "0.bag"), str(folder / "1.bag")]
    assert not (out / ".staging").exists()
    # what a hard kill can leave behind: a staged episode and a half-written manifest temp file
    (out / ".staging").mkdir()
    (out / ".staging" / "episode-x.parquet").write_bytes(b"partial")
    (out / "meta" / "episodes" / "chunk-000" / ".file-000.parquet.abc.tmp").write_bytes(b"partial")
    report = ingest([folder], out, _opts())
    assert [f.status for f in report.files] == ["skipped", "skipped", "ok", "ok"]
    assert not list((out / "meta").rglob(".*.tmp"))
    a, b = open_dataset(tmp_path / "clean"), open_dataset(out)
    assert [r["length"] for r in a.rows] == [r["length"] for r in b.rows]
    for x, y in zip(a.episodes(), b.episodes(), strict=True):
        assert x.encoded_images == y.encoded_images and np.array_equal(x.actions, y.actions)


def test_bare_db3_file(tmp_path: Path) -> None:
    import shutil

    bag = write_basic_log(tmp_path / "bag", "ros2-sqlite3", frames=4)
    bare = tmp_path / "bare.db3"
    shutil.copy(bag / "bag.db3", bare)
    report = ingest([bare], tmp_path / "out", _opts())
    assert report.to_dict()["samples"] == 4


def test_samples_stream_in_order(tmp_path: Path) -> None:
    for i in range(2):
        write_basic_log(tmp_path / f"{i}.bag", "ros1", frames=3 + i)
    ingest([tmp_path / "0.bag", tmp_path / "1.bag"], tmp_path / "out", _opts())
    ds = open_dataset(tmp_path / "out")
    samples = list(ds.samples())
    assert [(s.episode_index, s.frame_index) for s in samples] == [(0, 0), (0, 1), (0, 2)] + [(1, k) for k in range(4)]
    ep = ds.episode(1)
    assert np.array_equal(np.stack([s.action for s in samples[3:]]), ep.actions)
    assert np.array_equal(samples[4].images["camera_front"], ep.images["camera_front"][1])
    assert ds.num_samples == 7 and len(ds) == 2
