"""Flow and VO at the seed's large steps (0.5 m and 1-2 m between frames): coverage, error, convergence.

Flow: ``dense_lk`` on pairs whose motion reaches 100-290 px, beside OpenCV DIS (preset MEDIUM, one
thread) measured in the same run. Rows: today's defaults, the ``LARGE_MOTION`` parameters, and those
with a ``prior`` (an initial flow, as predicted motion gives one; its error is stated per pair).
Coverage = our valid pixels among the pixels with ground truth (interior, true target inside the
image); EPE = endpoint error (px), mean and median, on our valid pixels, with DIS scored on the same
pixels (DIS marks every pixel valid), and DIS on every pixel with ground truth. Also per displacement
band (true |flow|, px). Pairs:
- synthetic, always: scikit-image photographs at 512 and 1024 px moved by random homographies of up to
  140 / 200 px (exact ground truth: rendered at 2x and area-averaged, as in bench_optical_flow.py);
- real: scikit-image's stereo_motorcycle (left -> right, its disparity ground truth) and, when Debian's
  opencv-doc is installed, aloe (Middlebury, half and full size, with aloeGT.png) and graf 1 -> 3 (the
  homography H1to3p.xml, at full and half size: a 40 degree change of viewpoint that neither method
  follows: shown for the record).
Sparse flow: ``sparse_lk`` on Shi-Tomasi corners of pure shifts of 30-140 px at 512 and 1024 px with
today's 3 pyramid levels, the automatic depth (the new default) and that with a prior 7 px off, beside
OpenCV's own ``calcOpticalFlowPyrLK`` at 3 levels: share of corners tracked within 0.5 px.

VO: ``stereo_vo`` on NavCam pairs rendered by hil_sim (256 x 256, sensor noise) over terrain of the
default scenario's style, from poses 0.15, 0.5, 1.0 and 2.0 m apart (random headings, a few degrees
of turn, the rover on the terrain's surface). Converged = ok and translation error below the bound
printed with the table (2 cm + 3 % of the step). Baseline: today's call (default VOParams, no
prediction), and the same with MER's 0.75 m per-frame limit raised to 2.5 m; new: ``prior=`` the
motion predicted by wheel odometry (the true motion with 5 % scale error, 2 cm and 1 deg of noise),
which seeds the tracks, keeps the corners predicted to stay in view, and makes the plausibility
check relative to the prediction.

Run: ``.venv/bin/python bench/bench_large_steps.py`` (about a minute; ``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_optical_flow import homography_flow, random_homography, render_pair

from components.optical_flow import dense_lk, sparse_lk
from components.optical_flow.lucas_kanade import LARGE_MOTION
from components.optical_flow.synthetic import gray_photo
from components.visual_odometry import Pose, VOParams, so3_exp, stereo_vo
from fsw.provenance import banner
from hil_sim.camera import StereoRig

OPENCV_DATA = Path("/usr/share/doc/opencv-doc/examples/data")
BORDER_PX = 16
BANDS = ((0.0, 30.0), (30.0, 60.0), (60.0, 100.0), (100.0, 150.0), (150.0, 300.0))
Flow = npt.NDArray[np.float32]
Gray = npt.NDArray[np.uint8]
Mask = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class FlowPair:
    """Two frames, the true flow from the first to the second, where it is known, and a prior guess."""

    name: str
    prev: Gray
    curr: Gray
    truth: Flow
    known: Mask
    prior: Flow
    prior_note: str


def _read(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return np.asarray(image)


def _gray(path: Path) -> Gray:
    return np.asarray(cv2.cvtColor(_read(path), cv2.COLOR_BGR2GRAY), np.uint8)


def _inside(truth: Flow) -> Mask:
    """Pixels away from the border whose true target lies inside the image."""
    height, width = truth.shape[:2]
    ys, xs = np.mgrid[0:height, 0:width]
    tx, ty = xs + truth[..., 0], ys + truth[..., 1]
    mask = (tx >= 0) & (tx <= width - 1) & (ty >= 0) & (ty <= height - 1)
    mask[:BORDER_PX], mask[-BORDER_PX:], mask[:, :BORDER_PX], mask[:, -BORDER_PX:] = False, False, False, False
    return np.asarray(mask, np.bool_)


def synthetic_pairs(quick: bool) -> list[FlowPair]:
    """Photographs under random homographies; the prior is the flow of a second homography whose corners
    differ by up to 10 % of the largest motion (a prediction with that error)."""
    rng = np.random.default_rng(22)
    photos = ("camera", "astronaut", "chelsea") if quick else ("camera", "astronaut", "coffee", "chelsea", "rocket")
    sizes = ((512, 140.0),) if quick else ((512, 140.0), (1024, 200.0))
    pairs = []
    for size, max_motion in sizes:
        for photo in photos:
            homography = random_homography(rng, size, max_motion, pure_shift=False)
            prev, curr = render_pair(gray_photo(photo, size), homography)
            truth = homography_flow(homography, size, size)
            corners = np.array([[0, 0], [size - 1, 0], [size - 1, size - 1], [0, size - 1]], np.float32)
            moved = corners + truth[corners[:, 1].astype(int), corners[:, 0].astype(int)]
            guess = np.asarray(cv2.getPerspectiveTransform(
                corners, (moved + rng.uniform(-0.1, 0.1, (4, 2)) * max_motion).astype(np.float32)), np.float64)
            prior = homography_flow(guess, size, size)
            note = f"prior err {float(np.median(np.linalg.norm(prior - truth, axis=-1))):.0f} px"
            pairs.append(FlowPair(f"{photo} {size}", prev, curr, truth, _inside(truth), prior, note))
    return pairs


def _stereo_pair(name: str, left: Gray, right: Gray, disparity: npt.NDArray[np.float32], known: Mask) -> FlowPair:
    """Left -> right of a rectified pair: flow (-d, 0); the prior is the median disparity everywhere."""
    truth = np.stack([-disparity, np.zeros_like(disparity)], axis=-1).astype(np.float32)
    median = float(np.median(disparity[known]))
    prior = np.zeros_like(truth)
    prior[..., 0] = -median
    known = known & _inside(np.where(known[..., None], truth, 0.0).astype(np.float32))
    return FlowPair(name, left, right, truth, known, prior, f"prior: one disparity {median:.0f} px")


def real_pairs(quick: bool) -> list[FlowPair]:
    """stereo_motorcycle always; aloe and graf when opencv-doc's files are there (else a note is printed)."""
    import skimage.data

    left, right, disparity = skimage.data.stereo_motorcycle()
    known = np.isfinite(disparity)
    pairs = [_stereo_pair("motorcycle", cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY),
                          np.where(known, disparity, 0.0).astype(np.float32), known)]
    if not (OPENCV_DATA / "aloeGT.png").exists():
        print(f"  (opencv-doc not installed: no aloe and graf pairs; {OPENCV_DATA} missing)")
        return pairs
    aloe_left, aloe_right = _gray(OPENCV_DATA / "aloeL.jpg"), _gray(OPENCV_DATA / "aloeR.jpg")
    aloe_disparity = _read(OPENCV_DATA / "aloeGT.png", cv2.IMREAD_UNCHANGED).astype(np.float32)
    for scale in (0.5,) if quick else (0.5, 1.0):
        size = (round(aloe_left.shape[1] * scale), round(aloe_left.shape[0] * scale))
        small = [np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), np.uint8)
                 for image in (aloe_left, aloe_right)]
        disparity_small = cv2.resize(aloe_disparity, size, interpolation=cv2.INTER_NEAREST) * np.float32(scale)
        pairs.append(_stereo_pair(f"aloe x{scale:g}", small[0], small[1], disparity_small, disparity_small > 0))
    text = (OPENCV_DATA / "H1to3p.xml").read_text()
    found = re.search(r"<data>(.*?)</data>", text, re.S)
    if found is None:
        raise ValueError(f"{OPENCV_DATA / 'H1to3p.xml'}: no <data> element")
    homography = np.array([float(v) for v in found.group(1).split()]).reshape(3, 3)
    graf1, graf3 = _gray(OPENCV_DATA / "graf1.png"), _gray(OPENCV_DATA / "graf3.png")
    for scale in (1.0, 0.5):
        to_scaled = np.diag([scale, scale, 1.0])
        scaled = to_scaled @ homography @ np.linalg.inv(to_scaled)
        size = (round(graf1.shape[1] * scale), round(graf1.shape[0] * scale))
        a, b = (np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), np.uint8) for image in (graf1, graf3))
        truth = homography_flow(scaled, size[1], size[0])
        pairs.append(FlowPair(f"graf 1-3 x{scale:g}", a, b, truth, _inside(truth), np.zeros_like(truth), "no prior"))
    return pairs


def dis_medium(prev: Gray, curr: Gray) -> Flow:
    dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    return np.asarray(dis.calc(prev, curr, np.zeros((*prev.shape, 2), np.float32)), np.float32)


@dataclass(frozen=True)
class FlowScore:
    coverage: float
    mean: float
    median: float
    dis_mean: float
    dis_median: float


def score(flow: Flow, valid: Mask, dis: Flow, pair: FlowPair, band: Mask | None = None) -> FlowScore:
    region = pair.known if band is None else pair.known & band
    mask = valid & region
    ours = np.linalg.norm(flow - pair.truth, axis=-1)[mask]
    theirs = np.linalg.norm(dis - pair.truth, axis=-1)[mask]
    coverage = float(mask.sum() / max(region.sum(), 1))
    if ours.size == 0:
        return FlowScore(coverage, math.nan, math.nan, math.nan, math.nan)
    return FlowScore(coverage, float(ours.mean()), float(np.median(ours)), float(theirs.mean()),
                     float(np.median(theirs)))


def flow_methods() -> dict[str, Callable[[FlowPair], tuple[Flow, Mask]]]:
    return {
        "dense_lk defaults (today)": lambda pair: dense_lk(pair.prev, pair.curr),
        "dense_lk LARGE_MOTION": lambda pair: dense_lk(pair.prev, pair.curr, **LARGE_MOTION),
        "LARGE_MOTION + prior": lambda pair: dense_lk(pair.prev, pair.curr, prior=pair.prior, **LARGE_MOTION),
    }


def print_flow(pairs: list[FlowPair], title: str) -> None:
    print(f"{title}: coverage %, EPE mean/median px on our valid px, DIS MEDIUM on the same px, "
          "ratio ours/DIS (mean); DIS on all px with truth")
    totals: dict[str, list[tuple[float, float, float]]] = {}
    for pair in pairs:
        magnitude = np.linalg.norm(pair.truth, axis=-1)[pair.known]
        start = time.perf_counter()
        dis = dis_medium(pair.prev, pair.curr)
        dis_s = time.perf_counter() - start
        everywhere = np.linalg.norm(dis - pair.truth, axis=-1)[pair.known]
        print(f"  {pair.name} {pair.prev.shape[1]}x{pair.prev.shape[0]}, motion {magnitude.min():.0f}-"
              f"{magnitude.max():.0f} px ({pair.prior_note}); DIS on all px {everywhere.mean():.2f}/"
              f"{np.median(everywhere):.2f}, {1e3 * dis_s:.0f} ms")
        for label, method in flow_methods().items():
            start = time.perf_counter()
            flow, valid = method(pair)
            seconds = time.perf_counter() - start
            whole = score(flow, valid, dis, pair)
            ratio = whole.mean / whole.dis_mean if whole.dis_mean > 0 else math.nan
            totals.setdefault(label, []).append((whole.coverage, whole.mean, whole.dis_mean))
            bands = []
            for low, high in BANDS:
                band = (np.linalg.norm(pair.truth, axis=-1) >= low) & (np.linalg.norm(pair.truth, axis=-1) < high)
                if (band & pair.known).sum() < 0.02 * pair.known.sum():
                    continue
                part = score(flow, valid, dis, pair, band)
                bands.append(f"{low:.0f}-{high:.0f}: {100 * part.coverage:.0f}% {part.mean:.2f}/{part.dis_mean:.2f}")
            print(f"    {label:26s} cov {100 * whole.coverage:5.1f}%  EPE {whole.mean:6.2f}/{whole.median:5.2f}  "
                  f"DIS {whole.dis_mean:6.2f}/{whole.dis_median:5.2f}  ours/DIS {ratio:5.2f}  {1e3 * seconds:5.0f} ms"
                  f"   bands (cov, EPE ours/DIS mean): {'; '.join(bands)}")
    print(f"  summary over {len(pairs)} pairs: median coverage, and pairs with EPE mean <= DIS on the same px")
    for label, rows in totals.items():
        coverage = float(np.median([row[0] for row in rows]))
        no_worse = sum(1 for row in rows if row[1] <= row[2])
        print(f"    {label:26s} coverage median {100 * coverage:5.1f}%   EPE <= DIS in {no_worse}/{len(rows)} pairs")


def print_sparse(quick: bool) -> None:
    print("Sparse flow: corners tracked within 0.5 px, % (pure shifts at 53 deg; the prior is 7 px off)")
    for size in (512,) if quick else (512, 1024):
        for motion in (30.0, 60.0, 100.0, 140.0):
            cells = []
            for photo in ("camera", "astronaut", "chelsea"):
                shift = np.array([[1, 0, 0.6 * motion], [0, 1, 0.8 * motion], [0, 0, 1.0]])
                prev, curr = render_pair(gray_photo(photo, size), shift)
                corners = cv2.goodFeaturesToTrack(prev, 300, 0.01, 7)
                points = np.asarray(corners, np.float32).reshape(-1, 2)
                target = points + np.array([0.6 * motion, 0.8 * motion], np.float32)
                inside = (target[:, 0] < size - 1) & (target[:, 1] < size - 1)
                shares = []
                guess = target + np.array([6.0, -4.0], np.float32)
                for levels, prior in ((3, None), (None, None), (None, guess)):
                    tracked, status = sparse_lk(prev, curr, points, levels=levels, prior=prior)
                    good = status & (np.linalg.norm(tracked - target, axis=1) <= 0.5)
                    shares.append(100.0 * float(good[inside].mean()))
                opencv, found, _ = cv2.calcOpticalFlowPyrLK(prev, curr, points.reshape(-1, 1, 2), None,
                                                            winSize=(21, 21), maxLevel=3)
                good = (found.ravel() == 1) & (np.linalg.norm(opencv.reshape(-1, 2) - target, axis=1) <= 0.5)
                shares.append(100.0 * float(good[inside].mean()))
                cells.append(f"{photo} " + " / ".join(f"{share:5.1f}" for share in shares))
            print(f"  {size} px, {motion:3.0f} px: levels 3 / auto / auto + prior / OpenCV 3 levels:  "
                  + ";  ".join(cells))


# --- VO by step size -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VOCase:
    prev: tuple[Gray, Gray]
    curr: tuple[Gray, Gray]
    truth: Pose
    predicted: Pose


def vo_cases(step_m: float, count: int, seed: int) -> tuple[list[VOCase], StereoRig]:
    """Rendered NavCam pairs ``step_m`` apart over default-style terrain, with the true and predicted motion."""
    from hil_sim.camera import navcam_rig, rotation_world_from_body
    from hil_sim.render import sun_direction
    from hil_sim.scenario import load
    from hil_sim.sensors import StereoCamera
    from hil_sim.terrain import Terrain

    scenario = load("default")
    terrain = Terrain(dataclasses.replace(scenario.terrain, seed=seed))
    rng = np.random.default_rng(seed + int(100 * step_m))
    camera = StereoCamera(navcam_rig(256, 256), sun_direction=sun_direction(120.0, 35.0),
                          rng=np.random.default_rng(seed + 7))
    cases = []
    for _ in range(count):
        x, y = rng.uniform(0.0, 50.0), rng.uniform(-10.0, 10.0)
        yaw = rng.uniform(-math.pi, math.pi)
        turn = math.radians(rng.uniform(-4.0, 4.0))
        heading = yaw + 0.5 * turn
        x2, y2 = x + step_m * math.cos(heading), y + step_m * math.sin(heading)
        terrain.clear_area(float(x), float(y), 0.8)
        terrain.clear_area(float(x2), float(y2), 0.8)
        views = []
        for px, py, pyaw in ((x, y, yaw), (x2, y2, yaw + turn)):
            R = rotation_world_from_body(pyaw)
            position = np.array([px, py, float(terrain.height_at(float(px), float(py)))])
            frame = camera.capture(terrain, R, position)
            views.append(((frame.left, frame.right), camera.rig.left_pose(R, position)))
        (prev, prev_pose), (curr, curr_pose) = views
        R_true = prev_pose.R_world_from_cam.T @ curr_pose.R_world_from_cam
        t_true = prev_pose.cam_from_world(curr_pose.position)
        noise = rng.standard_normal(6)
        predicted = Pose(R_true @ so3_exp(np.radians(1.0) * noise[3:] / math.sqrt(3.0)),
                         t_true * (1.0 + 0.05 * math.copysign(1.0, noise[0])) + 0.02 * noise[:3] / math.sqrt(3.0))
        cases.append(VOCase(prev, curr, Pose(R_true, t_true), predicted))
    return cases, camera.rig


def error_bound_m(step_m: float) -> float:
    """Translation error under which a VO step counts as converged."""
    return 0.02 + 0.03 * step_m


def print_vo(quick: bool) -> None:
    steps = (0.15, 0.5, 1.0, 2.0)
    count = 8 if quick else 30
    print(f"VO by step size: stereo_vo on hil_sim NavCam pairs (256x256), {count} steps per size; converged = ok and "
          "|t - t_true| < 2 cm + 3 % of the step")
    for step_m in steps:
        cases, rig = vo_cases(step_m, count, seed=5)
        k = rig.intrinsics
        rows: dict[str, tuple[bool, VOParams]] = {
            "today (defaults, no prior)": (False, VOParams()),
            "no prior, limit 2.5 m": (False, VOParams(max_translation_m=2.5)),
            "prior = predicted motion": (True, VOParams()),
        }
        for label, (use_prior, params) in rows.items():
            errors: list[float] = []
            reasons: dict[str, int] = {}
            times: list[float] = []
            for case in cases:
                start = time.perf_counter()
                result = stereo_vo(*case.prev, *case.curr, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, baseline=rig.baseline_m,
                                   params=params, prior=case.predicted if use_prior else None)
                times.append(time.perf_counter() - start)
                if result.ok:
                    errors.append(float(np.linalg.norm(result.t - case.truth.t)))
                else:
                    key = result.reason.split(":")[0]
                    reasons[key] = reasons.get(key, 0) + 1
            good = sum(1 for error in errors if error < error_bound_m(step_m))
            errors_text = (f"error median {100 * float(np.median(errors)):.1f} cm, max {100 * max(errors):.1f} cm"
                           if errors else "no ok step")
            failures = ", ".join(f"{n}x {r}" for r, n in reasons.items())
            print(f"  {step_m:4.2f} m  {label:28s} converged {100 * good / len(cases):5.1f}% ({good}/{len(cases)}, "
                  f"ok {len(errors)})  {errors_text}  {1e3 * float(np.median(times)):.0f} ms"
                  + (f"  failures: {failures}" if failures else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer pairs and steps (smoke run)")
    parser.add_argument("--only", choices=("flow", "sparse", "vo"), help="run one section")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if args.only in (None, "flow"):
        print(f"LARGE_MOTION = {dict(LARGE_MOTION)}")
        print_flow(synthetic_pairs(args.quick), "Dense flow, synthetic homographies (exact truth)")
        print_flow(real_pairs(args.quick), "Dense flow, real pairs")
    if args.only in (None, "sparse"):
        print_sparse(args.quick)
    if args.only in (None, "vo"):
        print_vo(args.quick)


if __name__ == "__main__":
    print(banner("bench_large_steps"))
    main()
