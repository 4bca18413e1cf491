"""Experiment: the instruction classifier on end-effector-centred crops (layout out of view).

On `tabletop-goal-shuffled` (a new arrangement every episode). Reads the data of
`pipelines/bench/classifier.py --suite tabletop-goal-shuffled` (run it first), crops every frame to CROP x CROP pixels
around the end effector, which it locates by projecting the logged eef position (state[9:12]) with the
simulator's camera matrix (an oracle: logs from a real robot would need the camera calibration), and
trains/scores the unchanged compact classifier on the crops. Not a test; not part of the toolkit yet.

    python pipelines/bench/classifier_crop.py [--fraction 0.5 | --one-per-task] [--crop 40]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")

from forgevla_cli.dataset.reader import EpisodeRecord, open_dataset
from forgevla_cli.imaging import decode_image
from forgevla_cli.models.backbones import COMPACT_DEFAULTS
from forgevla_cli.models.classifier import Classifier
from forgevla_cli.models.labeling import EpisodeLabeler
from forgevla_cli.training.classifier import TrainOptions, train_classifier
from forgevla_cli.training.seed_set import SeedEpisode, SeedSet

FINGERS_PX = 6  # the fingertips sit a few pixels below the projected flange


def cropper(crop: int) -> Callable[[EpisodeRecord], list[bytes]]:
    from robosuite.utils.camera_utils import get_camera_transform_matrix

    from forgevla_cli.sim.suites import get_suite

    env = get_suite("tabletop-goal-shuffled").make_env()
    env.reset()
    matrix = get_camera_transform_matrix(env.sim, "taskview", 128, 128)

    def crops(ep: EpisodeRecord) -> list[bytes]:
        assert ep.states is not None
        out = []
        for enc, state in zip(ep.encoded_images["taskview"], ep.states, strict=True):
            p = matrix @ np.array([*state[9:12], 1.0])
            col, row = p[0] / p[2], p[1] / p[2]
            padded = np.pad(decode_image(enc), ((crop, crop), (crop, crop), (0, 0)), mode="edge")
            r, c = round(row) + crop + FINGERS_PX, round(col) + crop
            patch = padded[r - crop // 2 : r + crop // 2, c - crop // 2 : c + crop // 2]
            patch = cv2.resize(patch, (64, 64), interpolation=cv2.INTER_AREA)
            ok, buf = cv2.imencode(".png", patch[:, :, ::-1])
            assert ok
            out.append(buf.tobytes())
        return out

    return crops


def main() -> None:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("build/bench/classifier-tabletop-goal-shuffled"))
    ap.add_argument("--fraction", type=float, default=0.5)
    ap.add_argument("--one-per-task", action="store_true")
    ap.add_argument("--crop", type=int, default=40)
    args = ap.parse_args()
    torch.set_num_threads(2)
    crops = cropper(args.crop)
    seed = open_dataset(args.work / "seed-pool")
    instructions = seed.instructions or []
    episodes = [
        SeedEpisode(instructions.index(ep.task or ""), ep.source, crops(ep), ep.actions) for ep in seed.episodes()
    ]
    options = TrainOptions(
        backbone=dict(COMPACT_DEFAULTS), fraction=args.fraction, one_per_task=args.one_per_task, epochs=30
    )
    result = train_classifier(SeedSet(instructions, episodes, "taskview", 20.0, 7), options)
    report = result.report
    print(f"val {report['val_accuracy']} train {report['train_accuracy']} epochs {report['epochs_run']}")
    labeler = EpisodeLabeler(Classifier(result.payload), 64)
    site = open_dataset(args.work / "site-episodes")
    truth = {
        e["log"]: e["instruction"] for e in json.loads((args.work / "site-logs/labels.json").read_text())["episodes"]
    }
    held_out = list(site.episodes())
    predicted = labeler.label([labeler.prepare(crops(ep), ep.actions) for ep in held_out])
    hits = [instructions[p] == truth[Path(ep.source).name] for (p, _), ep in zip(predicted, held_out, strict=True)]
    print(f"held-out accuracy {np.mean(hits):.3f} over {len(hits)} episodes")


if __name__ == "__main__":
    main()
