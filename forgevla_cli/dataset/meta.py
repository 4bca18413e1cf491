"""A dataset's metadata, read and verified before anything trusts it: ``meta/info.json`` (format name and
version) and the episodes manifest (its columns)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.errors import DatasetError


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a dataset, validated for format name and version."""
    path = root / fmt.INFO
    try:
        if path.stat().st_size > fmt.MAX_INFO_BYTES:
            raise DatasetError(f"{path}: larger than {fmt.MAX_INFO_BYTES} bytes")
        info = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise DatasetError(f"{root}: not a forgevla dataset (no {fmt.INFO})") from err
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read: {err}") from err
    if not isinstance(info, dict) or info.get("format") != fmt.FORMAT_NAME:
        raise DatasetError(f"{path}: not a forgevla dataset")
    if info.get("format_version") != fmt.FORMAT_VERSION:
        raise DatasetError(
            f"{path}: dataset format version {info.get('format_version')} is not supported "
            f"(this forgevla reads version {fmt.FORMAT_VERSION})"
        )
    return info


def read_manifest(root: Path) -> pa.Table:
    """The episodes table (empty when no episode has been committed)."""
    path = root / fmt.EPISODES
    if not path.exists():
        return fmt.EPISODES_SCHEMA.empty_table()
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: cannot read manifest: {err}") from err
    missing = set(fmt.EPISODES_SCHEMA.names) - set(table.column_names)
    if missing:
        raise DatasetError(f"{path}: manifest lacks columns {sorted(missing)}")
    return table
