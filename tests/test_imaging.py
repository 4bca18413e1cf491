"""Strict decoding: truncated frames refused from their markers, libjpeg's warnings turned into one error."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from forgevla_cli.imaging import DecodeError, decode_image, decoder_messages, encoded_problem, strictly
from forgevla_cli.models.inputs import episode_inputs


def noisy_jpeg(size: int = 64, seed: int = 0) -> bytes:
    """A JPEG of noise: most of its bytes are entropy-coded data, which is what corruption hits."""
    img = np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return bytes(buf.tobytes())


def corrupt_jpeg(data: bytes) -> bytes:
    """Cut in the middle of the scan but closed with an end marker: libjpeg warns and returns an image."""
    return data[: len(data) * 3 // 4] + b"\xff\xd9"


def test_whole_images_pass_and_truncated_ones_are_named() -> None:
    jpg = noisy_jpeg()
    png = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))[1]
    assert encoded_problem(jpg) is None and encoded_problem(png.tobytes()) is None
    assert encoded_problem(jpg + b"\0\0\0") is None  # padding after the end marker, as some cameras write
    assert encoded_problem(jpg[:-100]) == "truncated JPEG (no end-of-image marker)"
    assert encoded_problem(png.tobytes()[:-4]) == "truncated PNG (no IEND chunk)"
    assert encoded_problem(b"GIF89a") == "stored image is neither JPEG nor PNG"
    with pytest.raises(DecodeError, match=r"^truncated JPEG"):
        decode_image(jpg[:-100])


def test_libjpeg_warnings_become_the_error_and_never_reach_stderr(capfd: pytest.CaptureFixture[str]) -> None:
    bad = corrupt_jpeg(noisy_jpeg())
    assert encoded_problem(bad) is None  # the markers are fine: only the decoder can tell
    with pytest.raises(DecodeError) as err:
        strictly(decode_image, bad)
    assert str(err.value) == "Corrupt JPEG data: premature end of data segment"
    assert strictly(decode_image, noisy_jpeg()).shape == (64, 64, 3)
    assert capfd.readouterr().err == ""


def test_other_text_written_during_a_capture_still_reaches_stderr(capfd: pytest.CaptureFixture[str]) -> None:
    with decoder_messages() as found:
        os.write(2, b"progress 3/4\n")
        decode_image(corrupt_jpeg(noisy_jpeg()))
    assert found == ["Corrupt JPEG data: premature end of data segment"]
    assert capfd.readouterr().err == "progress 3/4\n"


def test_strict_episode_inputs_name_the_frame() -> None:
    frames = [noisy_jpeg(seed=k) for k in range(4)]
    frames[2] = corrupt_jpeg(frames[2])
    actions = np.zeros((4, 2), np.float32)
    norm = (np.zeros(2, np.float32), np.ones(2, np.float32))
    with pytest.raises(DecodeError) as err:
        episode_inputs(frames, actions, (32, 32), *norm, strict=True)
    assert str(err.value) == "frame 2: Corrupt JPEG data: premature end of data segment"
    frames[2] = frames[2][:-50]
    with pytest.raises(DecodeError) as err:
        episode_inputs(frames, actions, (32, 32), *norm)
    assert str(err.value) == "frame 2: truncated JPEG (no end-of-image marker)"
