"""Keeping the server's resident memory flat while it streams N memory-mapped update files: pages of a
block are dropped once read, and large temporaries go back to the system when freed. Linux (glibc)
only; elsewhere these do nothing."""

from __future__ import annotations

import contextlib
import ctypes
import mmap
import sys
from typing import Any

import torch

_LIBC: Any = None


def _libc() -> Any:
    global _LIBC
    if _LIBC is None:
        _LIBC = ctypes.CDLL(None, use_errno=True)
    return _LIBC


def return_freed_memory() -> None:
    """Serve allocations over 1 MiB with their own mappings (glibc ``M_MMAP_THRESHOLD``), so the block
    temporaries of the passes go back to the system when freed instead of growing the heap."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(AttributeError, OSError):
            _libc().mallopt(-3, 1 << 20)  # M_MMAP_THRESHOLD


def release_pages(t: torch.Tensor) -> None:
    """Drop a memory-mapped tensor's pages from this process (Linux ``MADV_DONTNEED``; they stay in the
    page cache and fault back in if read again), so streaming N files keeps the resident set flat."""
    if not sys.platform.startswith("linux") or t.numel() == 0:
        return
    page = mmap.PAGESIZE
    start = t.data_ptr()
    lo = -(-start // page) * page
    hi = (start + t.numel() * t.element_size()) // page * page
    if hi > lo:
        _libc().madvise(ctypes.c_void_p(lo), ctypes.c_size_t(hi - lo), 4)  # MADV_DONTNEED
