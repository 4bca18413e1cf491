"""LIBERO-Goal by LeRobot's protocol: init-state lists (chosen on 40-49, reported on 0-9), the 8-D state
(LeRobot's) or the 16-D one a checkpoint records, hard resets, and rollouts side by side: the same
checkpoint, seed and init states give the same episodes (success, length and final state, exactly) with
one environment per worker, several, and two workers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forgevla_cli.errors import UsageError
from forgevla_cli.jobs.evaluate import EvalOptions, check_options, check_policy_source, episode_groups, evaluate
from forgevla_cli.sim.libero.client import LEROBOT_STATE, PROPRIO_STATE, Frame, libero_python
from forgevla_cli.sim.libero.tasks import INIT_STATES, parse_init_states
from tests.cli.test_cli import run
from tests.sim.libero_checkpoint import untrained_checkpoint

STOVE = 7


def test_init_state_lists() -> None:
    assert parse_init_states("0-9") == tuple(range(10)) and parse_init_states("40-49") == tuple(range(40, 50))
    assert parse_init_states("0, 3,5-6") == (0, 3, 5, 6) and len(parse_init_states(f"0-{INIT_STATES - 1}")) == 50
    for bad, why in (("50-59", "not 59"), ("9-0", "runs backwards"), ("0-9,5", "named twice"), ("a", ""), ("", ""),
                     ("-3", ""), ("1-", "")):  # fmt: skip
        with pytest.raises(ValueError, match=rf"^bad init-state list .*within 0-49.*{why}"):
            parse_init_states(bad)
    code, _, err = run("evaluate", "expert", "--suite", "libero-goal", "--init-states", "45-55")
    assert code == 2 and err.strip().splitlines() == [
        "ERROR: --init-states: bad init-state list '45-55': expected e.g. 0-9, 40-49 or 0,3,5 within 0-49 (a task has "
        "init states 0-49, not 55)"
    ], err
    code, _, err = run("evaluate", "expert", "--suite", "libero-goal", "--init-states", "40-49", "-n", "5")
    assert code == 2 and "10 init states for 5 episodes per task" in err and len(err.strip().splitlines()) == 1, err
    code, _, err = run("evaluate", "expert", "--suite", "tabletop-reach", "--init-states", "0-9")
    assert code == 2 and "init states are LIBERO's; suite tabletop-reach seeds its episodes" in err, err
    with pytest.raises(UsageError, match="envs per worker 0: 1-16"):
        check_options(EvalOptions("libero-goal", (0,), 1, envs_per_worker=0))
    with pytest.raises(UsageError, match="camera size 8: 16-480"):
        check_options(EvalOptions("libero-goal", (0,), 1, camera_size=8))
    # a checkpoint's episodes go envs_per_worker at a time, each job one task's; the expert's one by one
    opts = EvalOptions("libero-goal", (1, 7), 5, envs_per_worker=2, init_states=(40, 41, 42, 43, 44))
    assert episode_groups("c.pt", opts) == [(1, (0, 1)), (1, (2, 3)), (1, (4,)), (7, (0, 1)), (7, (2, 3)), (7, (4,))]
    assert episode_groups("expert", opts)[:2] == [(1, (0,)), (1, (1,))]


def test_state_layouts(tmp_path: Path) -> None:
    """LeRobot's 8-D state by default, the 16-D proprioception for checkpoints that recorded it; another
    width is refused before any rollout."""
    libero_python()
    frame = Frame(0, False, {}, np.arange(8, dtype=np.float32), joint_pos=np.arange(9, dtype=np.float32) + 10)
    assert len(LEROBOT_STATE) == 8 and len(PROPRIO_STATE) == 16
    assert np.array_equal(frame.policy_state(8), frame.state) and frame.policy_state(16)[:9].tolist() == list(
        range(10, 19)
    )
    for dim in (8, 16):
        check_policy_source(str(untrained_checkpoint(tmp_path / f"s{dim}.pt", dim)), "libero-goal")
    with pytest.raises(UsageError, match=r"12-D state.*a 8-D or 16-D state"):
        check_policy_source(str(untrained_checkpoint(tmp_path / "s12.pt", 12)), "libero-goal")


def test_same_episodes_side_by_side_and_across_workers(tmp_path: Path) -> None:
    """Hard resets and a fixed model batch: each episode depends on its init state alone, not on the
    episodes in the environments beside it or on the worker that ran it (an untrained policy moves the
    arm, so the final states tell the episodes apart). Under -j2 episode 41 is its worker's first (a render
    context and a model made afresh); under -j1 it follows episode 40 (the pooled context, the cached
    model): its actions come from the frames, so equal final states say the frames were equal too."""
    ckpt = str(untrained_checkpoint(tmp_path / "c.pt", 8))
    states = (40, 41)

    def episodes(envs: int, workers: int) -> list[tuple[int, int, bool, int, tuple[float, ...] | None]]:
        seen: list = []
        opts = EvalOptions("libero-goal", (STOVE,), 2, init_states=states, envs_per_worker=envs, max_steps=8)
        report = evaluate(ckpt, opts, workers, on_episode=seen.append)
        assert report["episodes"] == 2 and report["restarts"] == [] and report["init_states"] == [40, 41]
        return [(o.episode, o.seed, o.success, o.length, o.final_state) for o in seen]

    one = episodes(1, 1)
    assert [e[1] for e in one] == list(states) and all(e[3] == 8 for e in one)
    assert len({e[4] for e in one}) == 2  # two init states, two different endings
    assert episodes(2, 1) == one
    assert episodes(1, 2) == one
    # a checkpoint of the 16-D state and one camera: that camera rendered, that state given
    other = str(untrained_checkpoint(tmp_path / "p.pt", 16, cameras=("robot0_eye_in_hand",)))
    opts = EvalOptions("libero-goal", (STOVE,), 1, init_states=(0,), max_steps=4)
    assert evaluate(other, opts, 1)["per_task"][0]["lengths"] == [4]
