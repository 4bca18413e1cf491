"""Task-level non-i.i.d. partition (paper Section 5.1): each client holds s of the M tasks."""

from __future__ import annotations


def partition(num_tasks: int, clients: int, tasks_per_client: int) -> list[list[int]]:
    """Client c holds tasks (c*s + j) mod M for j < s: consecutive blocks that wrap around, so every
    task is held by floor or ceil of N*s/M clients."""
    return [sorted({(c * tasks_per_client + j) % num_tasks for j in range(tasks_per_client)}) for c in range(clients)]


def split_counts(total: int, parts: int) -> list[int]:
    """``total`` items over ``parts`` holders, as even as possible (the first ones get the remainder)."""
    return [total // parts + (1 if i < total % parts else 0) for i in range(parts)]


def client_plan(num_tasks: int, clients: int, tasks_per_client: int, per_task: int) -> list[dict[int, int]]:
    """Per client: task -> how many of that task's ``per_task`` client episodes it holds."""
    owners = partition(num_tasks, clients, tasks_per_client)
    plan: list[dict[int, int]] = [{} for _ in range(clients)]
    for t in range(num_tasks):
        holders = [c for c in range(clients) if t in owners[c]]
        for c, n in zip(holders, split_counts(per_task, len(holders)), strict=True):
            if n:
                plan[c][t] = n
    return plan


def task_sequence(counts: dict[int, int]) -> tuple[int, ...]:
    """A task list for ``forgevla simulate`` (episode k gets tasks[k % len]) with these counts."""
    seq: list[int] = []
    left = dict(counts)
    while any(left.values()):
        for t in sorted(left):
            if left[t]:
                seq.append(t)
                left[t] -= 1
    return tuple(seq)
