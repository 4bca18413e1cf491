"""The collapse statistics on constructed latents, against their closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from forgevla_cli.analysis.collapse import collapse_stats, subsample, tsne_2d
from forgevla_cli.experiment.partition import client_plan, partition, split_counts, task_sequence


def orthogonal_tasks(k: int, theta: float, per_task: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Task j's samples: cos(theta) e_j +- sin(theta) e_{k+i}, symmetric, so their mean is cos(theta) e_j."""
    d = k + per_task
    z, t = [], []
    for j in range(k):
        for i in range(per_task // 2):
            for sign in (1.0, -1.0):
                v = np.zeros(d)
                v[j] = math.cos(theta)
                v[k + i] = sign * math.sin(theta)
                z.append(v)
                t.append(j)
    return np.array(z), np.array(t)


@pytest.mark.parametrize("theta", [0.1, 0.4, 1.0])
def test_orthogonal_tasks_margin_is_one_over_spread(theta: float) -> None:
    z, t = orthogonal_tasks(4, theta, per_task=4)
    s = collapse_stats(z * 3.0, t)  # scale does not matter: latents are normalised
    assert s.tasks == [0, 1, 2, 3] and s.counts == [4, 4, 4, 4]
    np.testing.assert_allclose(s.distances, 1.0 - np.eye(4), atol=1e-12)
    np.testing.assert_allclose(s.spread, 1.0 - math.cos(theta), atol=1e-12)
    np.testing.assert_allclose(s.nearest, 1.0, atol=1e-12)
    assert s.margin == pytest.approx(1.0 / (1.0 - math.cos(theta)))


def test_two_tasks_at_an_angle() -> None:
    phi = 0.3
    a = np.array([[1.0, 0.0, 0.1], [1.0, 0.0, -0.1]])
    b = np.array([[math.cos(phi), math.sin(phi), 0.1], [math.cos(phi), math.sin(phi), -0.1]])
    s = collapse_stats(np.vstack([a, b]), np.array([0, 0, 5, 5]))
    assert s.tasks == [0, 5]
    assert s.distances[0, 1] == pytest.approx(1.0 - math.cos(phi))
    spread = 1.0 - 1.0 / math.sqrt(1.01)  # each sample's cosine to its own mean
    assert s.margin == pytest.approx((1.0 - math.cos(phi)) / spread)


def test_collapsed_tasks_have_no_margin() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(size=(400, 8)) + np.array([5.0, 0, 0, 0, 0, 0, 0, 0])
    t = np.arange(400) % 4  # four tasks drawn from one distribution
    collapsed = collapse_stats(z, t)
    apart = collapse_stats(z + 5.0 * np.eye(8)[1 + t], t)  # the same noise, the tasks pushed apart
    assert collapsed.margin < 0.1
    assert apart.margin > 5 * collapsed.margin


def test_one_task_and_bad_shapes() -> None:
    s = collapse_stats(np.ones((3, 2)), np.zeros(3))
    assert math.isnan(s.margin) and s.to_dict()["mean_nearest_distance"] == 0.0
    with pytest.raises(ValueError, match="do not match"):
        collapse_stats(np.ones((3, 2)), np.zeros(2))


def test_tsne_and_subsample() -> None:
    z, t = orthogonal_tasks(3, 0.2, per_task=20)
    xy = tsne_2d(z)
    assert xy.shape == (len(z), 2) and np.isfinite(xy).all()
    pick = subsample(len(z), t, 30)
    assert len(pick) == 30 and sorted(np.bincount(t[pick]).tolist()) == [10, 10, 10]
    assert len(subsample(len(z), t, 1000)) == len(z)


def test_partition_is_task_level_non_iid() -> None:
    owners = partition(10, 10, 3)
    assert owners[0] == [0, 1, 2] and owners[3] == [0, 1, 9]
    assert all(len(o) == 3 for o in owners)
    assert all(sum(t in o for o in owners) == 3 for t in range(10))  # every task held by 3 clients
    plan = client_plan(10, 10, 3, 18)
    assert all(sum(p[t] for p in plan if t in p) == 18 for t in range(10))
    assert split_counts(7, 3) == [3, 2, 2]
    seq = task_sequence({4: 2, 1: 3})
    assert sorted(seq) == [1, 1, 1, 4, 4] and seq[:2] == (1, 4)
