"""The README's quick start, run as written: its marked blocks, in a copy of the repository's samples, with no
``forgevla`` on PATH until the README's own ``source .venv/bin/activate`` puts it there.

Every fenced block under "## Set-up and quick start" carries a marker comment right above it:
``<!-- doctest -->`` (run in bash), ``<!-- doctest: lerobot -->`` (run, needs ``.venv-lerobot``),
``<!-- doctest: lerobot, file=NAME -->`` (saved as NAME in the current folder, as the README asks) or
``<!-- doctest: skip (why) -->`` (shown, not run: the set-up itself). The run blocks form one bash script,
so a ``cd`` carries on to the next block as in a user's terminal.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.reader import open_dataset
from tests.compat.lerobot import LEROBOT_VENV, SETUP_HINT, SHIM_DIR, lerobot_available

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
SECTION = "## Set-up and quick start"
WORK = Path("build/quickstart")  # where the quick start works, relative to the repository's root
MARKER = re.compile(r"<!--\s*doctest(?::\s*(?P<opts>.*?))?\s*-->\s*\n```(?P<lang>\w*)\n(?P<body>.*?)^```", re.M | re.S)
FENCE = re.compile(r"^```\w*\n.*?^```", re.M | re.S)


@dataclass(frozen=True)
class Block:
    """One marked fenced block of the quick start."""

    lang: str
    body: str
    skip: bool
    lerobot: bool
    file: str | None


def quickstart_section(readme: str) -> str:
    """The text from the quick-start heading to the next second-level heading."""
    start = readme.index(SECTION + "\n")
    end = readme.find("\n## ", start + len(SECTION))
    return readme[start : end if end >= 0 else len(readme)]


def quickstart_blocks(readme: str) -> list[Block]:
    """The section's marked blocks in order; every fenced block of the section must be marked."""
    section = quickstart_section(readme)
    blocks = []
    for m in MARKER.finditer(section):
        opts = [o.strip() for o in (m["opts"] or "").split(",") if o.strip()]
        files = [o.removeprefix("file=") for o in opts if o.startswith("file=")]
        blocks.append(
            Block(
                m["lang"],
                m["body"],
                any(o.startswith("skip") for o in opts),
                "lerobot" in opts,
                next(iter(files), None),
            )
        )
    fences = len(FENCE.findall(section))
    assert fences == len(blocks), f"{fences} fenced blocks in the quick start, {len(blocks)} with a doctest marker"
    return blocks


def script(blocks: list[Block], with_lerobot: bool) -> str:
    """One bash script of the run blocks, each file block written where the script then stands."""
    lines = ["set -euo pipefail", "trap 'echo \"README command failed ($?): $BASH_COMMAND\" >&2' ERR"]
    for b in blocks:
        if b.skip or (b.lerobot and not with_lerobot):
            continue
        if b.file is not None:
            assert "README_EOF" not in b.body
            lines.append(f"cat > {b.file} <<'README_EOF'\n{b.body}README_EOF")
        else:
            assert b.lang in ("sh", "bash", "console", ""), b.lang
            lines.append(b.body)
    return "\n".join(lines) + "\n"


def user_env(home: Path) -> dict[str, str]:
    """The environment of a newcomer's shell: no venv active and no forgevla on PATH; caches in ``home``."""
    drop = ("VIRTUAL_ENV", "PYTHON", "HF_", "CONDA")
    env = {k: v for k, v in os.environ.items() if not k.startswith(drop)}
    path = [d for d in env.get("PATH", "").split(os.pathsep) if d and not (Path(d) / "forgevla").exists()]
    env.update(
        PATH=os.pathsep.join(path),
        HOME=str(home),
        XDG_CACHE_HOME=str(home / ".cache"),
        HF_HOME=str(home / ".cache" / "huggingface"),
        OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"),
        OMP_WAIT_POLICY="PASSIVE",  # torch's threads sleep when they wait: a CI machine's cores are shared
    )
    assert shutil.which("forgevla", path=env["PATH"]) is None
    return env


@pytest.fixture(scope="module")
def quickstart(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """The quick start run in a copy of the repository's samples, beside links to the venvs set-up made."""
    venv = Path(sys.prefix)
    if not (venv / "bin" / "activate").is_file() or not (venv / "bin" / "forgevla").is_file():
        pytest.fail(f"the tests must run in the project venv (`make setup`), not {venv}")
    repo = tmp_path_factory.mktemp("readme") / "forgevla"
    shutil.copytree(REPO / "samples", repo / "samples", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(SHIM_DIR, repo / "tests" / "compat" / "shim", ignore=shutil.ignore_patterns("__pycache__"))
    (repo / ".venv").symlink_to(venv, target_is_directory=True)
    if lerobot_available():
        (repo / ".venv-lerobot").symlink_to(LEROBOT_VENV, target_is_directory=True)
    text = script(quickstart_blocks(README.read_text(encoding="utf-8")), with_lerobot=lerobot_available())
    (repo.parent / "quickstart.sh").write_text(text)
    home = repo.parent / "home"
    home.mkdir()
    proc = subprocess.run(["bash", str(repo.parent / "quickstart.sh")], cwd=repo, env=user_env(home),
                          capture_output=True, text=True, timeout=900)  # fmt: skip
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return repo / WORK, proc


def test_every_quickstart_block_is_marked_and_runs_the_main_commands() -> None:
    blocks = quickstart_blocks(README.read_text(encoding="utf-8"))
    run = "\n".join(b.body for b in blocks if not b.skip and b.file is None)
    assert "source .venv/bin/activate" in run
    for command in ("forgevla inspect", "forgevla ingest", "forgevla train-classifier", "forgevla annotate"):
        assert command in run, command
    assert any(b.lerobot and b.file for b in blocks) and any(b.lerobot and not b.file for b in blocks)


def test_quickstart_ingests_and_annotates_the_samples(
    quickstart: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    work, proc = quickstart
    logs = sorted(p.name for p in (work / "../../samples/sites/site-a/logs").glob("*.bag"))
    assert all(name in proc.stdout for name in logs)  # inspect reported every bag
    episodes = open_dataset(work / "episodes")
    assert len(episodes) == len(logs) and {r["task"] for r in episodes.rows} == {None}
    assert (work / "classifier.pt").is_file()
    triplets = open_dataset(work / "triplets")
    instructions = (work / "../../samples/instructions.txt").read_text().split("\n")
    assert len(triplets) == len(logs)
    assert all(r["task"] in instructions for r in triplets.rows), [r["task"] for r in triplets.rows]
    archive = open_dataset(work / "archive")
    assert len(archive) == len(open_dataset(work / "../../samples/seed")) and {r["task"] for r in archive.rows} == {
        None
    }


def test_quickstart_lerobot_snippet_reads_the_triplets(
    quickstart: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    if not lerobot_available():
        pytest.skip(f"LeRobot venv not found at {LEROBOT_VENV}: {SETUP_HINT}")
    work, proc = quickstart
    first = open_dataset(work / "triplets").rows[0]["task"]
    lines = [line for line in proc.stdout.splitlines() if "torch.Size([3, 128, 128])" in line]
    assert lines == [f"{first} torch.Size([3, 128, 128]) 10 tasks"], proc.stdout[-2000:]
    assert first != fmt.NO_TASK


def test_an_unmarked_block_in_the_quick_start_is_refused() -> None:
    marked = f"{SECTION}\n<!-- doctest -->\n```sh\nforgevla inspect logs/\n```\n"
    assert [b.body for b in quickstart_blocks(marked + "\n## Commands\n```sh\nls\n```\n")] == [
        "forgevla inspect logs/\n"
    ]
    with pytest.raises(AssertionError, match="2 fenced blocks in the quick start, 1 with a doctest marker"):
        quickstart_blocks(marked + "```sh\nforgevla annotate episodes/\n```\n")
