"""Benchmark of `components.tracker.TargetTracker` against OpenCV's CSRT and a plain NCC tracker.

Sequences: real photographs shipped with scikit-image, warped into 320 x 240 frames by a known similarity
per frame (pan, roll to +-15 deg, progressive zoom to 2x, camera shake, Gaussian noise), so every frame's
true box is exact. One more sequence hides the target under a rock (the moon photo's boulder) for 5
frames. Three "stress" sequences add what a similarity cannot model: the ground's foreshortening changing
(target image stretched 1.67x vertically over the approach), exposure swinging +-35 %, noise sigma 8;
they are reported apart from the targets.

CSRT lives in opencv-contrib, which cannot share a venv with the project's opencv-python-headless; it runs
as a subprocess from a separate venv on the same frames (saved as .npy in a temporary folder):

    python3 -m venv /tmp/csrt-venv
    /tmp/csrt-venv/bin/pip install opencv-contrib-python-headless==5.1.0.95 scikit-image

Run: ``.venv/bin/python bench/bench_tracker.py [--repeats N] [--csrt-python PATH]``. Timings are the median
per-frame time over all frames of a sequence, then the median over repeats: wall-clock ms, and CPU ms
(process time, all threads) which is less disturbed when other jobs share the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import skimage.data

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from components.tracker import TargetTracker
from components.tracker.synthetic import (
    Sequence,
    approach_poses,
    centre_errors,
    cover_box,
    render_sequence,
)
from fsw.provenance import banner

FRAME_SIZE = (320, 240)
N_FRAMES = 120
NOISE_SIGMA = 5.0
BOX_PHOTO_PX = 56.0  # target box side in photo pixels; 42 px in the first frame (scale 0.75)
STRESS_NOISE_SIGMA = 8.0
OCCLUDED_FRAMES = range(50, 55)
DEFAULT_CSRT_PYTHON = "/tmp/csrt-venv/bin/python"


@dataclass(frozen=True)
class Scene:
    name: str
    photo: npt.NDArray[np.uint8]
    target_xy: tuple[float, float]
    occluded: bool = False
    stress: bool = False


@dataclass(frozen=True)
class Run:
    """One tracker on one sequence: boxes [N, 4], ok flags [N], per-frame wall and CPU ms (medians)."""

    boxes: npt.NDArray[np.float64]
    ok: npt.NDArray[np.bool_]
    ms_per_frame: float
    cpu_ms_per_frame: float
    states: list[str]


@dataclass(frozen=True)
class Row:
    """One tracker's figures on one sequence (or summed over several)."""

    mean_error: float
    tracked: int
    frames: int
    ms: float
    cpu_ms: float


class FrameTimer:
    """Collects per-frame wall and CPU times of one repeat and keeps the per-repeat medians."""

    def __init__(self) -> None:
        self.wall_ms: list[float] = []
        self.cpu_ms: list[float] = []
        self._frame_wall: list[float] = []
        self._frame_cpu: list[float] = []

    def start(self) -> None:
        self._t0 = (time.perf_counter(), time.process_time())

    def stop(self) -> None:
        self._frame_wall.append(time.perf_counter() - self._t0[0])
        self._frame_cpu.append(time.process_time() - self._t0[1])

    def end_repeat(self) -> None:
        self.wall_ms.append(1000.0 * statistics.median(self._frame_wall))
        self.cpu_ms.append(1000.0 * statistics.median(self._frame_cpu))
        self._frame_wall, self._frame_cpu = [], []

    def medians(self) -> tuple[float, float]:
        return statistics.median(self.wall_ms), statistics.median(self.cpu_ms)


def bgr(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    return np.ascontiguousarray(image[:, :, ::-1]) if image.ndim == 3 else image


def scenes() -> list[Scene]:
    """Textured targets in scikit-image's photographs; gravel and the moon's crater stand in for Mars."""
    return [
        Scene("astronaut", bgr(skimage.data.astronaut()), (265.0, 290.0)),
        Scene("coffee", bgr(skimage.data.coffee()), (390.0, 150.0)),
        Scene("chelsea", bgr(skimage.data.chelsea()), (230.0, 150.0)),
        Scene("rocket", bgr(skimage.data.rocket()), (320.0, 200.0)),
        Scene("gravel", skimage.data.gravel(), (256.0, 256.0)),
        Scene("moon-crater", skimage.data.moon(), (120.0, 90.0)),
        Scene("gravel+occlusion", skimage.data.gravel(), (300.0, 220.0), occluded=True),
        Scene("stress:astronaut", bgr(skimage.data.astronaut()), (265.0, 290.0), stress=True),
        Scene("stress:gravel", skimage.data.gravel(), (256.0, 256.0), stress=True),
        Scene("stress:moon-crater", skimage.data.moon(), (120.0, 90.0), stress=True),
    ]


def build_sequence(scene: Scene, seed: int) -> Sequence:
    rng = np.random.default_rng(seed)
    poses = approach_poses(N_FRAMES, FRAME_SIZE, rng)
    box = (BOX_PHOTO_PX, BOX_PHOTO_PX)
    if scene.stress:
        t = np.linspace(0.0, 1.0, N_FRAMES)
        return render_sequence(scene.photo, scene.target_xy, box, poses, FRAME_SIZE, STRESS_NOISE_SIGMA, rng,
                               squash=list(0.6 + 0.4 * t), exposure=list(1.0 + 0.35 * np.sin(3.0 * np.pi * t)))
    sequence = render_sequence(scene.photo, scene.target_xy, box, poses, FRAME_SIZE, NOISE_SIGMA, rng)
    if not scene.occluded:
        return sequence
    rock = skimage.data.moon()[60:120, 90:150]  # the moon's boulder as an occluding rock
    frames = sequence.frames.copy()
    for k in OCCLUDED_FRAMES:
        frames[k] = cover_box(frames[k], tuple(sequence.boxes[k]), rock)
    return Sequence(frames, sequence.boxes)


def run_ours(sequence: Sequence, repeats: int) -> Run:
    timer = FrameTimer()
    boxes = np.zeros_like(sequence.boxes)
    ok = np.zeros(len(sequence.boxes), dtype=bool)
    states: list[str] = []
    for _ in range(repeats):
        tracker = TargetTracker()
        tracker.init(sequence.frames[0], tuple(sequence.boxes[0]))
        boxes[0], ok[0] = sequence.boxes[0], True
        states = ["tracking"]
        for k in range(1, len(sequence.frames)):
            timer.start()
            ok[k], boxes[k] = tracker.update(sequence.frames[k])
            timer.stop()
            states.append(tracker.state.value)
        timer.end_repeat()
    return Run(boxes.copy(), ok.copy(), *timer.medians(), states)


def run_ncc(sequence: Sequence, repeats: int) -> Run:
    """Plain baseline: fixed template, cv2.matchTemplate at 3 scales in a window around the last box."""
    timer = FrameTimer()
    boxes = np.zeros_like(sequence.boxes)
    ok = np.ones(len(sequence.boxes), dtype=bool)
    for _ in range(repeats):
        gray0 = cv2.cvtColor(sequence.frames[0], cv2.COLOR_BGR2GRAY) if sequence.frames.ndim == 4 \
            else sequence.frames[0]
        x, y, w, h = (round(v) for v in sequence.boxes[0])
        template = gray0[y:y + h, x:x + w]
        cx, cy, scale = x + w / 2.0, y + h / 2.0, 1.0
        boxes[0] = sequence.boxes[0]
        for k in range(1, len(sequence.frames)):
            timer.start()
            frame = sequence.frames[k]
            gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            cx, cy, scale = ncc_step(gray, template, cx, cy, scale)
            timer.stop()
            boxes[k] = (cx - w * scale / 2.0, cy - h * scale / 2.0, w * scale, h * scale)
        timer.end_repeat()
    return Run(boxes.copy(), ok, *timer.medians(), ["-"] * len(ok))


def ncc_step(gray: npt.NDArray[np.uint8], template: npt.NDArray[np.uint8], cx: float, cy: float,
             scale: float) -> tuple[float, float, float]:
    best = (-2.0, cx, cy, scale)
    rows, cols = gray.shape
    for candidate in (scale / 1.03, scale, scale * 1.03):
        tw = max(4, round(template.shape[1] * candidate))
        th = max(4, round(template.shape[0] * candidate))
        resized = cv2.resize(template, (tw, th), interpolation=cv2.INTER_LINEAR)
        x0, y0 = max(0, round(cx - tw)), max(0, round(cy - th))
        x1, y1 = min(cols, round(cx + tw)), min(rows, round(cy + th))
        if x1 - x0 <= tw or y1 - y0 <= th:
            continue
        scores = cv2.matchTemplate(gray[y0:y1, x0:x1], resized, cv2.TM_CCOEFF_NORMED)
        _, peak, _, (px, py) = cv2.minMaxLoc(scores)
        if peak > best[0]:
            best = (peak, x0 + px + tw / 2.0, y0 + py + th / 2.0, candidate)
    return best[1], best[2], best[3]


CSRT_SCRIPT = textwrap.dedent("""
    import json, statistics, sys, time
    import cv2, numpy as np
    folder, repeats = sys.argv[1], int(sys.argv[2])
    manifest = json.load(open(folder + "/manifest.json"))
    out = {}
    for name in manifest:
        frames = np.load(folder + "/" + name + ".npy")
        if frames.ndim == 3:
            frames = np.stack([cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in frames])
        box0 = tuple(int(round(v)) for v in manifest[name])
        wall, cpu = [], []
        for _ in range(repeats):
            tracker = cv2.TrackerCSRT.create()
            tracker.init(frames[0], box0)
            boxes, oks, frame_wall, frame_cpu = [list(box0)], [True], [], []
            for frame in frames[1:]:
                start, start_cpu = time.perf_counter(), time.process_time()
                ok, box = tracker.update(frame)
                frame_wall.append(time.perf_counter() - start)
                frame_cpu.append(time.process_time() - start_cpu)
                boxes.append([float(v) for v in box]); oks.append(bool(ok))
            wall.append(1000.0 * statistics.median(frame_wall))
            cpu.append(1000.0 * statistics.median(frame_cpu))
        out[name] = {"boxes": boxes, "ok": oks, "ms": statistics.median(wall), "cpu_ms": statistics.median(cpu),
                     "version": cv2.__version__}
    json.dump(out, open(folder + "/csrt.json", "w"))
""")


def run_csrt(named: dict[str, Sequence], python: str, repeats: int) -> dict[str, Run] | str:
    """CSRT results per sequence, or a string saying why CSRT could not run."""
    if not Path(python).exists():
        return f"{python} not found (create the CSRT venv as in this file's docstring)"
    with tempfile.TemporaryDirectory(prefix="bench_tracker_") as folder:
        for name, sequence in named.items():
            np.save(Path(folder) / f"{name}.npy", sequence.frames)
        (Path(folder) / "manifest.json").write_text(json.dumps({n: list(s.boxes[0]) for n, s in named.items()}))
        (Path(folder) / "csrt.py").write_text(CSRT_SCRIPT)
        done = subprocess.run([python, str(Path(folder) / "csrt.py"), folder, str(repeats)], capture_output=True,
                              text=True, check=False)
        if done.returncode != 0:
            return f"CSRT subprocess failed: {done.stderr.strip().splitlines()[-1:]}"
        raw = json.loads((Path(folder) / "csrt.json").read_text())
    return {name: Run(np.array(r["boxes"]), np.array(r["ok"]), float(r["ms"]), float(r["cpu_ms"]),
                      ["-"] * len(r["ok"])) for name, r in raw.items()}


def describe(name: str, run: Run, truth: Sequence, exclude: range | None = None) -> tuple[float, int, int]:
    keep = np.ones(len(run.ok), dtype=bool)
    if exclude is not None:
        keep[list(exclude)] = False
    errors = centre_errors(run.boxes, truth.boxes)[keep]
    tracked = int(run.ok[keep].sum())
    print(f"  {name:5s} mean err {errors.mean():7.2f} px  max {errors.max():7.2f} px  tracked "
          f"{tracked:3d}/{int(keep.sum())}  {run.ms_per_frame:6.2f} ms/frame ({run.cpu_ms_per_frame:6.2f} CPU)")
    return float(errors.mean()), tracked, int(keep.sum())


def occlusion_report(name: str, run: Run, truth: Sequence) -> None:
    """How a tracker behaves while the target is hidden and how soon it has it again."""
    errors = centre_errors(run.boxes, truth.boxes)
    hidden = list(OCCLUDED_FRAMES)
    claimed = [k for k in hidden if run.ok[k]]
    after = range(OCCLUDED_FRAMES.stop, len(run.ok))
    back = next((k for k in after if run.ok[k] and errors[k] <= 2.0), None)
    delay = "never" if back is None else f"{back - OCCLUDED_FRAMES.stop} frame(s) after it reappeared"
    states = ",".join(run.states[k] for k in hidden)
    print(f"  {name:5s} while hidden: ok=True on {len(claimed)}/{len(hidden)} frames "
          f"(error on those: {', '.join(f'{errors[k]:.1f}' for k in claimed) or '-'}); states [{states}]")
    print(f"        re-acquired (ok and error <= 2 px): {delay}; mean error after: "
          f"{errors[list(after)].mean():.2f} px")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--csrt-python", default=DEFAULT_CSRT_PYTHON)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()

    named = {scene.name: build_sequence(scene, args.seed + i) for i, scene in enumerate(scenes())}
    occluded = {scene.name for scene in scenes() if scene.occluded}
    print(f"{len(named)} sequences x {N_FRAMES} frames, {FRAME_SIZE[0]}x{FRAME_SIZE[1]}, noise sigma {NOISE_SIGMA}, "
          f"roll +-15 deg, zoom 0.75 -> 1.5 (2x), repeats {args.repeats}; OpenCV {cv2.__version__} "
          f"({cv2.getNumThreads()} threads)")
    ours = {name: run_ours(seq, args.repeats) for name, seq in named.items()}
    ncc = {name: run_ncc(seq, args.repeats) for name, seq in named.items()}
    csrt = run_csrt(named, args.csrt_python, args.repeats)
    if isinstance(csrt, str):
        print(f"CSRT unavailable: {csrt}; baseline is the plain NCC tracker only")

    stressed = {scene.name for scene in scenes() if scene.stress}
    totals: dict[str, list[Row]] = {"ours": [], "csrt": [], "ncc": []}
    stress_totals: dict[str, list[Row]] = {"ours": [], "csrt": [], "ncc": []}
    for name, truth in named.items():
        hidden = OCCLUDED_FRAMES if name in occluded else None
        print(f"{name}" + (" (occluded frames excluded from error and tracked counts)" if hidden else ""))
        runs = [("ours", ours[name]), ("ncc", ncc[name])]
        if not isinstance(csrt, str):
            runs.insert(1, ("csrt", csrt[name]))
        for label, run in runs:
            mean_err, tracked, total = describe(label, run, truth, hidden)
            row = Row(mean_err, tracked, total, run.ms_per_frame, run.cpu_ms_per_frame)
            (stress_totals if name in stressed else totals)[label].append(row)
        if hidden:
            for label, run in runs:
                occlusion_report(label, run, truth)

    summary = summarise("main sequences", totals)
    summarise("stress sequences (slant, exposure, noise 8; not part of the targets)", stress_totals)
    ok_err = all(r.mean_error <= 2.0 for r in totals["ours"])
    ok_ms = summary["ours"].ms <= 5.0
    all_tracked = all(r.tracked == r.frames for r in totals["ours"])
    base = "csrt" if "csrt" in summary else "ncc"
    print(f"targets (main sequences): every mean error <= 2 px {'met' if ok_err else 'MISSED'}; every frame "
          f"tracked {'met' if all_tracked else 'MISSED'}; median <= 5 ms/frame {'met' if ok_ms else 'MISSED'} "
          f"(baseline for ratios: {base})")


def summarise(title: str, totals: dict[str, list[Row]]) -> dict[str, Row]:
    """Print and return each tracker's mean of per-sequence mean errors and median ms/frame, and the ratios."""
    print(f"summary, {title} (mean of per-sequence mean errors; median over sequences of ms/frame):")
    summary: dict[str, Row] = {}
    for label, rows in totals.items():
        if not rows:
            continue
        total = Row(statistics.mean(r.mean_error for r in rows), sum(r.tracked for r in rows),
                    sum(r.frames for r in rows), statistics.median(r.ms for r in rows),
                    statistics.median(r.cpu_ms for r in rows))
        summary[label] = total
        print(f"  {label:5s} mean err {total.mean_error:6.2f} px   tracked {total.tracked}/{total.frames}   "
              f"{total.ms:6.2f} ms/frame ({total.cpu_ms:6.2f} CPU)")
    for label in ("csrt", "ncc"):
        if label in summary:
            ours, other = summary["ours"], summary[label]
            print(f"  ratio ours/{label}: error x{ours.mean_error / other.mean_error:.3f}, "
                  f"wall time x{ours.ms / other.ms:.3f}, CPU time x{ours.cpu_ms / other.cpu_ms:.3f}")
    return summary


if __name__ == "__main__":
    print(banner("bench_tracker"))
    main()
