"""LIBERO-Goal's ten tasks as the benchmark lists them (`libero_goal`, in its order): the task name (the BDDL
file's stem), the instruction LeRobot gives a policy (the name with spaces: ``task.language``) and the BDDL's
own goal. Checked against the installed benchmark by tests/sim/test_libero.py."""

from __future__ import annotations

HORIZON = 300
"""LIBERO-Goal's step limit in LeRobot's evaluation (after the 10 settle steps)."""

LIBERO_GOAL: tuple[tuple[str, str, str], ...] = (
    (
        "open_the_middle_drawer_of_the_cabinet",
        "open the middle drawer of the cabinet",
        "(Open wooden_cabinet_1_middle_region)",
    ),
    ("put_the_bowl_on_the_stove", "put the bowl on the stove", "(On akita_black_bowl_1 flat_stove_1_cook_region)"),
    (
        "put_the_wine_bottle_on_top_of_the_cabinet",
        "put the wine bottle on top of the cabinet",
        "(On wine_bottle_1 wooden_cabinet_1_top_side)",
    ),
    (
        "open_the_top_drawer_and_put_the_bowl_inside",
        "open the top drawer and put the bowl inside",
        "(In akita_black_bowl_1 wooden_cabinet_1_top_region)",
    ),
    (
        "put_the_bowl_on_top_of_the_cabinet",
        "put the bowl on top of the cabinet",
        "(On akita_black_bowl_1 wooden_cabinet_1_top_side)",
    ),
    (
        "push_the_plate_to_the_front_of_the_stove",
        "push the plate to the front of the stove",
        "(On plate_1 main_table_stove_front_region)",
    ),
    ("put_the_cream_cheese_in_the_bowl", "put the cream cheese in the bowl", "(On cream_cheese_1 akita_black_bowl_1)"),
    ("turn_on_the_stove", "turn on the stove", "(Turnon flat_stove_1)"),
    ("put_the_bowl_on_the_plate", "put the bowl on the plate", "(On akita_black_bowl_1 plate_1)"),
    ("put_the_wine_bottle_on_the_rack", "put the wine bottle on the rack", "(On wine_bottle_1 wine_rack_1_top_region)"),
)
"""(name, instruction, BDDL goal) per task, index = position."""

INIT_STATES = 50
"""Init states per task in LIBERO-Goal's files (checked against the installed benchmark by the tests).
LeRobot's evaluation runs the first 10 (0-9); the LIBERO paper all 50."""


def parse_init_states(spec: str) -> tuple[int, ...]:
    """``0-9``, ``40-49`` or ``0,3,5`` (parts may mix) -> the init states, in order; a list out of
    0..INIT_STATES-1, reversed, repeated or not numbers is one :class:`ValueError` naming it."""
    out: list[int] = []
    bad = f"bad init-state list {spec!r}: expected e.g. 0-9, 40-49 or 0,3,5 within 0-{INIT_STATES - 1}"
    for part in str(spec).split(","):
        part = part.strip()
        lo_text, dash, hi_text = part.partition("-")
        if not lo_text.strip().isdigit() or (dash and not hi_text.strip().isdigit()):
            raise ValueError(bad)
        lo = int(lo_text)
        hi = int(hi_text) if dash else lo
        if hi < lo:
            raise ValueError(f"{bad} ({part} runs backwards)")
        if hi >= INIT_STATES:
            raise ValueError(f"{bad} (a task has init states 0-{INIT_STATES - 1}, not {hi})")
        out.extend(range(lo, hi + 1))
    if len(set(out)) != len(out):
        raise ValueError(f"{bad} (an init state is named twice)")
    return tuple(out)
