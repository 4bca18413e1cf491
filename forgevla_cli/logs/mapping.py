"""Which topics are cameras, actions and states: from flags/config, else the only candidate of each role."""

from __future__ import annotations

import re
from collections.abc import Mapping as MappingType
from collections.abc import Sequence
from dataclasses import dataclass, field

from forgevla_cli.errors import ForgevlaError, LogError, MappingError, UsageError
from forgevla_cli.logs.messages import IMAGE_TYPES, VECTOR_TYPES, normalize_msgtype
from forgevla_cli.validate import check_name

ACTION_NAME = re.compile(r"action|cmd|command", re.IGNORECASE)
_CAMERA_SUFFIXES = {"image_raw", "image", "compressed", "image_color", "image_rect", "image_rect_color", "rgb"}


@dataclass(frozen=True)
class StreamSpec:
    """One mapped stream: a topic (or HDF5 key), an optional field selection, and a name."""

    topic: str
    field: str | None = None
    name: str = ""

    def label(self) -> str:
        return f"{self.topic}:{self.field}" if self.field else self.topic


@dataclass(frozen=True)
class StreamMapping:
    """The streams an episode is built from; the first camera is the time reference."""

    cameras: tuple[StreamSpec, ...]
    actions: tuple[StreamSpec, ...]
    states: tuple[StreamSpec, ...]
    notes: tuple[str, ...] = field(default=(), compare=False)


def parse_spec(text: str) -> StreamSpec:
    """``TOPIC`` or ``TOPIC:FIELD`` (ROS names cannot hold ``:``)."""
    topic, _, rest = text.partition(":")
    if not topic:
        raise MappingError("<flags>", f"bad stream {text!r}: expected TOPIC or TOPIC:FIELD")
    return StreamSpec(topic, rest or None)


def camera_name(topic: str) -> str:
    """A short camera name from a topic: ``/camera/front/image_raw/compressed`` -> ``camera_front``."""
    parts = [p for p in topic.strip("/").split("/") if p]
    while len(parts) > 1 and parts[-1] in _CAMERA_SUFFIXES:
        parts.pop()
    if parts and parts[0] == "obs" and len(parts) > 1:
        parts = parts[1:]
    name = "_".join(parts) or "camera"
    return re.sub(r"[^A-Za-z0-9_]", "_", name)


def check_camera_names(cameras: Sequence[str], label: str, error: type[ForgevlaError] = UsageError) -> None:
    """Each ``TOPIC:NAME`` camera's NAME a safe name (it becomes a column and a file name): checked
    when the flags or forgevla.toml are read, before any log or output folder is touched."""
    for text in cameras:
        name = text.partition(":")[2]
        if name:
            check_name(name, f"{label}: camera name", error)


def _named_cameras(specs: Sequence[StreamSpec]) -> tuple[StreamSpec, ...]:
    """Each camera's name: the ``:NAME`` given (a checked name: it becomes a column and a file name), else
    one made from its topic."""
    names = [check_name(s.field, "camera name") if s.field else camera_name(s.topic) for s in specs]
    if len(set(names)) != len(names):
        names = [re.sub(r"[^A-Za-z0-9_]", "_", s.topic.strip("/")) for s in specs]
    return tuple(StreamSpec(s.topic, None, n) for s, n in zip(specs, names, strict=True))


def resolve_mapping(
    path: str,
    topics: MappingType[str, str],
    cameras: Sequence[str],
    actions: Sequence[str],
    states: Sequence[str],
    no_state: bool,
) -> StreamMapping:
    """Check the requested topics against a log's ``topics`` (name -> msgtype) or choose them.

    A role left unset takes its only candidate (and says so in ``notes``); with several candidates
    it is an error that lists them. States are optional: with no candidate there are none.
    """
    notes: list[str] = []
    kinds = {name: normalize_msgtype(t) for name, t in topics.items()}

    def check(specs: Sequence[str], allowed: frozenset[str] | None, role: str) -> list[StreamSpec]:
        out = []
        for text in specs:
            spec = parse_spec(text)
            if spec.topic not in kinds:
                raise MappingError(
                    path, f"{role} topic {spec.topic} is not in this log (topics: {', '.join(sorted(kinds)) or 'none'})"
                )
            if allowed is not None and kinds[spec.topic] not in allowed:
                raise LogError(path, f"{role} topic {spec.topic} has unsupported message type {kinds[spec.topic]}")
            out.append(spec)
        return out

    image_topics = sorted(n for n, t in kinds.items() if t in IMAGE_TYPES)
    vector_topics = sorted(n for n, t in kinds.items() if t in VECTOR_TYPES)

    cams = check(cameras, IMAGE_TYPES, "camera")
    if not cams:
        if len(image_topics) != 1:
            what = "no camera topic" if not image_topics else "several camera topics"
            raise MappingError(path, f"{what}; choose with --camera (candidates: {', '.join(image_topics) or 'none'})")
        cams = [StreamSpec(image_topics[0])]
        notes.append(f"camera: {image_topics[0]} (the only image topic)")

    acts = check(actions, VECTOR_TYPES, "action")
    if not acts:
        action_candidates = sorted(n for n, t in kinds.items() if ACTION_NAME.search(n) and t not in IMAGE_TYPES)
        if len(action_candidates) != 1:
            pool = action_candidates or vector_topics
            what = "no action topic" if not action_candidates else "several action topics"
            raise MappingError(path, f"{what}; choose with --action (candidates: {', '.join(pool) or 'none'})")
        if kinds[action_candidates[0]] not in VECTOR_TYPES:
            topic = action_candidates[0]
            raise LogError(path, f"action topic {topic} has unsupported message type {kinds[topic]}")
        acts = [StreamSpec(action_candidates[0])]
        notes.append(f"action: {action_candidates[0]} (the only action topic)")

    sts = check(states, VECTOR_TYPES, "state")
    if not sts and not no_state:
        used = {s.topic for s in acts}
        pool = [n for n in vector_topics if n not in used and not ACTION_NAME.search(n)]
        if len(pool) > 1:
            raise MappingError(
                path,
                f"several state topics; choose with --state (repeatable) or --no-state (candidates: {', '.join(pool)})",
            )
        if pool:
            sts = [StreamSpec(pool[0])]
            notes.append(f"state: {pool[0]} (the only state topic)")
    if no_state:
        sts = []
    return StreamMapping(_named_cameras(cams), tuple(acts), tuple(sts), tuple(notes))
