"""``torchvision.io`` stand-in: ``VideoReader`` with the PyAV backend only.

Behaves like torchvision's ``VideoReader`` under ``torchvision.set_video_backend("pyav")``, which is the path
``lerobot.datasets.video_utils.decode_video_frames_torchvision`` takes when torchcodec is not installed: iterating
yields ``{"data": uint8 tensor C x H x W (RGB), "pts": seconds as float}``; ``seek(t)`` goes to the last key frame
at or before ``t``; ``.container`` is the open ``av`` container.
"""

from __future__ import annotations

import io as _io
from collections.abc import Iterator
from typing import Any

import torch

from .. import _unsupported, get_video_backend


class VideoReader:
    def __init__(self, src: str | bytes = "", stream: str = "video", num_threads: int = 0) -> None:
        import av

        self.backend = get_video_backend()
        if self.backend != "pyav":
            raise _unsupported(f"VideoReader with backend {self.backend!r}")
        if isinstance(src, bytes):
            src = _io.BytesIO(src)  # type: ignore[assignment]
        elif not isinstance(src, str) or src == "":
            raise TypeError("VideoReader: src must be a non-empty path or a bytes object")
        stream_type, _, stream_id = stream.partition(":")
        if stream_type != "video":
            raise _unsupported(f"VideoReader stream {stream!r}")
        self.container = av.open(src, metadata_errors="ignore")
        self._stream = self.container.streams.video[int(stream_id or 0)]
        if num_threads:
            self._stream.thread_count = num_threads
        self._frames = self.container.decode(self._stream)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return self

    def __next__(self) -> dict[str, Any]:
        import av

        try:
            frame = next(self._frames)
        except av.error.EOFError:
            raise StopIteration from None
        pts = float(frame.pts * frame.time_base)
        data = torch.from_numpy(frame.to_rgb().to_ndarray()).permute(2, 0, 1)
        return {"data": data, "pts": pts}

    def seek(self, time_s: float, keyframes_only: bool = False) -> VideoReader:
        # like torchvision's pyav backend: always a backward seek to a key frame (PyAV has no accurate seek)
        offset = round(max(time_s, 0.0) / self._stream.time_base)
        self.container.seek(offset, backward=True, any_frame=False, stream=self._stream)
        self._frames = self.container.decode(self._stream)
        return self

    def get_metadata(self) -> dict[str, Any]:
        s = self._stream
        duration = float(s.duration * s.time_base) if s.duration is not None else float("nan")
        rate = float(s.average_rate) if s.average_rate is not None else float("nan")
        return {"video": {"fps": [rate], "duration": [duration]}}


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    raise AttributeError(str(_unsupported(f"torchvision.io.{name}")))


__all__ = ["VideoReader"]
