"""The frames of one episode in a LeRobot video file (PyAV), kept losslessly as PNG so that forgevla's
frame pipeline (validation, training, annotation) treats them like any stored image."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from forgevla_cli.errors import DatasetError

TOLERANCE_S = 1e-4
"""LeRobot's ``tolerance_s``: a decoded frame belongs to the timestamp it is this close to."""


def episode_frames(path: Path, start_s: float, fps: float, count: int) -> list[bytes]:
    """The ``count`` frames at ``start_s + k / fps`` of a video file, each the decoded frame nearest its
    time (as LeRobot's reader picks them), PNG-encoded; a frame missing from the file is an error."""
    import av

    wanted = start_s + np.arange(count) / fps
    out: list[bytes | None] = [None] * count
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if stream.time_base is None:
                raise DatasetError(f"{path}: video stream without a time base")
            container.seek(max(0, int(start_s / stream.time_base)), stream=stream, backward=True, any_frame=False)
            best = np.full(count, np.inf)
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * stream.time_base)
                if t > wanted[-1] + 1.0 / fps:
                    break
                k = int(np.argmin(np.abs(wanted - t)))
                gap = abs(wanted[k] - t)
                if gap < best[k] and gap <= 0.5 / fps:
                    ok, buf = cv2.imencode(".png", cv2.cvtColor(frame.to_ndarray(format="rgb24"), cv2.COLOR_RGB2BGR))
                    if not ok:
                        raise DatasetError(f"{path}: frame at {t:.3f} s does not encode")
                    best[k], out[k] = gap, buf.tobytes()
    except (OSError, av.FFmpegError) as err:
        raise DatasetError(f"{path}: cannot decode: {err}") from err
    missing = [k for k, f in enumerate(out) if f is None]
    if missing:
        raise DatasetError(f"{path}: no frame at {wanted[missing[0]]:.4f} s (frame {missing[0]} of the episode)")
    return [f for f in out if f is not None]
