"""`render` and `calibrate`: synthetic frames and calibration from image files.

    render leds --points 0 0 0.58 0.05 0 0.57 --out runs/frames          # left_000.png, right_000.png, ...
    render boards --count 20 --out runs/boards                           # checkerboard pairs of the default rig
    calibrate stereo --images runs/boards --out runs/stereo.yaml         # K, dist, R, T, RMS
    calibrate base --calibration runs/stereo.yaml --images runs/leds --out runs/stereo.yaml

`render` uses the default simulated rig (contarm_vision.rig) or --calibration;
`calibrate base` takes one pair per calibration LED (the rig's LEDs unless
--leds FILE gives an (n, 3) YAML list in contarm_base [m]).
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import yaml

from contarm_bringup.cli import OneLineParser
from contarm_vision.calibrate import calibrate_stereo, register_base
from contarm_vision.camera import CalibrationError, StereoCalibration
from contarm_vision.detect import DetectionError
from contarm_vision.render import render_checkerboard, render_leds
from contarm_vision.rig import CALIBRATION_LEDS, board_poses, default_rig
from contarm_vision.stereo import TriangulationError


def _pairs(directory: Path):
    lefts = sorted(directory.glob("left_*.png"))
    if not lefts:
        raise CalibrationError(f"no left_*.png in {directory}")
    for left in lefts:
        right = left.with_name("right_" + left.name[5:])
        a, b = cv2.imread(str(left), cv2.IMREAD_GRAYSCALE), cv2.imread(str(right), cv2.IMREAD_GRAYSCALE)
        if a is None or b is None:
            raise CalibrationError(f"cannot read the pair {left.name} / {right.name}")
        yield a, b


def render_main(argv=None) -> int:
    p = OneLineParser(prog="render", description="Render synthetic stereo frames of LEDs or checkerboards.")
    p.add_argument("what", choices=["leds", "boards"])
    p.add_argument("--points", type=float, nargs="+", default=[], help="LED positions x y z ... [m]")
    p.add_argument("--calibration-leds", action="store_true", help="the rig's calibration LEDs, one per pair")
    p.add_argument("--count", type=int, default=20, help="checkerboard poses")
    p.add_argument("--calibration", type=Path, help="camera model YAML (default: the simulated rig)")
    p.add_argument("--noise", type=float, default=2.0, help="read noise std [grey levels]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        rig = StereoCalibration.from_yaml(args.calibration) if args.calibration else default_rig()
    except CalibrationError as error:
        print(f"render: {error}", file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.what == "leds":
        points = CALIBRATION_LEDS if args.calibration_leds else np.asarray(args.points, float)
        if points.size == 0 or points.size % 3:
            print("render: --points needs x y z triples (or --calibration-leds)", file=sys.stderr)
            return 2
        frames = [(render_leds(rig.left, q[None], noise_std=args.noise, rng=rng),
                   render_leds(rig.right, q[None], noise_std=args.noise, rng=rng)) for q in points.reshape(-1, 3)]
    else:
        frames = [(render_checkerboard(rig.left, R, t, noise_std=args.noise, rng=rng),
                   render_checkerboard(rig.right, R, t, noise_std=args.noise, rng=rng))
                  for R, t in board_poses(args.count, args.seed + 1)]
    for k, (a, b) in enumerate(frames):
        cv2.imwrite(str(args.out / f"left_{k:03d}.png"), a)
        cv2.imwrite(str(args.out / f"right_{k:03d}.png"), b)
    print(f"render: {len(frames)} pairs -> {args.out}")
    return 0


def calibrate_main(argv=None) -> int:
    p = OneLineParser(prog="calibrate", description="Calibrate the stereo pair, or register it to contarm_base.")
    p.add_argument("what", choices=["stereo", "base"])
    p.add_argument("--images", type=Path, required=True, help="directory of left_*.png / right_*.png pairs")
    p.add_argument("--squares", type=int, nargs=2, default=[9, 7], help="checkerboard squares across, down")
    p.add_argument("--square", type=float, default=0.025, help="square side [m]")
    p.add_argument("--calibration", type=Path, help="with base: the stereo calibration to register")
    p.add_argument("--leds", type=Path, help="with base: YAML list of LED positions [m] in contarm_base")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        if args.what == "stereo":
            result = calibrate_stereo(_pairs(args.images), tuple(args.squares), args.square)
            print(f"calibrate: stereo RMS {result.rms:.3f} px")
        else:
            if args.calibration is None:
                raise CalibrationError("calibrate base needs --calibration")
            known = np.asarray(yaml.safe_load(args.leds.read_text()), float) if args.leds else CALIBRATION_LEDS
            frames = list(_pairs(args.images))
            if len(frames) != len(known):
                raise CalibrationError(f"{len(frames)} pairs for {len(known)} LEDs")
            result = register_base(StereoCalibration.from_yaml(args.calibration), frames, known)
            print(f"calibrate: base registration residual {result.base_residual * 1000:.3f} mm")
    except (CalibrationError, DetectionError, TriangulationError, OSError, ValueError) as error:
        print(f"calibrate: {error}", file=sys.stderr)
        return 2
    result.to_yaml(args.out)
    return 0
