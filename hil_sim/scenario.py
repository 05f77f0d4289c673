"""Scenarios: TOML files saying which world, which rover start, which goal, which faults, which deployment.

A scenario file (`hil_sim/scenarios/*.toml`) has these tables (only `[scenario]` is required):

```toml
[scenario]          # name, description, deployment (a file in fsw/deployments/), seed, time_limit_s, mode
[world]             # seed (terrain; default: the run seed), clear_radius_m
[world.terrain]     # any hil_sim.terrain.TerrainConfig field (size_x_m, resolution_m, [[world.terrain.ramps]], ...)
[world.sun]         # azimuth_deg (from north, clockwise), elevation_deg
[[world.rocks]]     # extra rocks: x, y, diameter_m, height_m, albedo
[start]             # x, y, yaw_deg (counter-clockwise from east)
[goal]              # x, y, tolerance_m
[[waypoints]]       # x, y (driven in order before the goal)
[target]            # science target: x, y, diameter_m, height_m, albedo (placed as a distinctive rock)
[plan]              # speed_m_s, turn_rate_rad_s (for the open-loop driver)
[sensors]           # simulator sensor settings (navcam_rate_hz, navcam_width, ...)
[[faults]]          # kind, start_s, end_s, target, params, id (see hil_sim.faults)
```

Mode is one of the seed paper's operation modes (Table 1): direct_control, safeguarded,
science_target_reaching, long_range_traverse. A bad file is refused with a ValueError naming the file,
the key, the value and the reason: among others, a non-finite number anywhere (TOML has `nan` and
`inf`), a scenario name that is not a plain name (it names the output folder), and sizes beyond the
physical bounds the terrain kernels hold (`hil_sim.terrain.MAX_*`). `fsw` calls `list_scenarios`,
`check_file` and `prepare_run`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

import fsw
from fsw.deployment import non_finite
from hil_sim.faults import Fault, FaultEntry, check_faults, located_message
from hil_sim.terrain import MAX_ROCK_DIAMETER_M, MAX_ROCK_HEIGHT_M, Terrain, TerrainConfig

SCENARIO_DIR = Path(__file__).parent / "scenarios"
DEPLOYMENTS_DIR = Path(fsw.__file__).parent / "deployments"

MODES = ("direct_control", "safeguarded", "science_target_reaching", "long_range_traverse")
Mode = Literal["direct_control", "safeguarded", "science_target_reaching", "long_range_traverse"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Albedo = Annotated[float, msgspec.Meta(gt=0.0, le=1.0)]
RockDiameter = Annotated[float, msgspec.Meta(gt=0.0, le=MAX_ROCK_DIAMETER_M)]
RockHeight = Annotated[float, msgspec.Meta(gt=0.0, le=MAX_ROCK_HEIGHT_M)]
PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+\-]*")
"""A scenario name: it names the run's output folder (runs/<name>-<seed>), so no separators."""


class _Table(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of the scenario tables: unknown keys are refused."""


class ScenarioHeader(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    name: str
    description: str = ""
    deployment: str = "sil_open_loop"
    seed: Annotated[int, msgspec.Meta(ge=0)] = 0
    time_limit_s: Annotated[float, msgspec.Meta(gt=0.0, le=86400.0)] = 60.0
    mode: Mode = "direct_control"


class RockEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    x: float
    y: float
    diameter_m: RockDiameter
    height_m: RockHeight
    albedo: Albedo = 0.18


class SunEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    azimuth_deg: float = 120.0
    elevation_deg: Annotated[float, msgspec.Meta(gt=0.0, le=90.0)] = 35.0


class WorldEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    seed: Annotated[int, msgspec.Meta(ge=0)] | None = None
    clear_radius_m: Annotated[float, msgspec.Meta(ge=0.0)] = 2.0
    terrain: dict[str, Any] = {}
    sun: SunEntry = SunEntry()
    rocks: list[RockEntry] = []


class PoseEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    x: float = 0.0
    y: float = 0.0
    yaw_deg: float = 0.0


class GoalEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    x: float
    y: float
    tolerance_m: Positive = 0.5


class PointEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    x: float
    y: float


class TargetEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    x: float
    y: float
    diameter_m: RockDiameter = 0.5
    height_m: RockHeight = 0.25
    albedo: Albedo = 0.55


class PlanEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.2
    turn_rate_rad_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.2


class SensorsEntry(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Simulator sensor settings (same names as the simulator's parameters)."""

    navcam_rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] | None = None
    navcam_width: Annotated[int, msgspec.Meta(ge=16, le=2048)] | None = None
    navcam_height: Annotated[int, msgspec.Meta(ge=16, le=2048)] | None = None
    loccam_rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] | None = None
    truth_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] | None = None
    publish_depth: bool | None = None
    image_noise: bool | None = None


class ScenarioFile(_Table, frozen=True, kw_only=True, forbid_unknown_fields=True):
    scenario: ScenarioHeader
    world: WorldEntry = WorldEntry()
    start: PoseEntry = PoseEntry()
    goal: GoalEntry | None = None
    waypoints: list[PointEntry] = []
    target: TargetEntry | None = None
    plan: PlanEntry = PlanEntry()
    sensors: SensorsEntry = SensorsEntry()
    faults: list[FaultEntry] = []


@dataclass(frozen=True)
class Scenario:
    """A scenario that passed every check."""

    path: Path
    file: ScenarioFile
    terrain: TerrainConfig
    faults: list[Fault]
    deployment_path: Path

    @property
    def name(self) -> str:
        return self.file.scenario.name

    def terrain_config(self, run_seed: int) -> TerrainConfig:
        """The terrain config with its seed: the world's, or the run seed when the world gives none."""
        seed = self.file.world.seed if self.file.world.seed is not None else run_seed
        return dataclasses.replace(self.terrain, seed=seed)

    def route(self) -> list[tuple[float, float]]:
        """Waypoints then the goal, as (x, y)."""
        points = [(w.x, w.y) for w in self.file.waypoints]
        if self.file.goal is not None:
            points.append((self.file.goal.x, self.file.goal.y))
        return points


@dataclass(frozen=True)
class PreparedRun:
    """What `fsw run --scenario` needs: deployment file, parameter overrides, seed and time limit."""

    name: str
    seed: int
    deployment_path: Path
    overrides: dict[str, dict[str, Any]]
    time_limit_s: float
    scenario: Scenario


def resolve(name_or_path: str | Path) -> Path:
    """A scenario file given as a path or as the name of a shipped scenario."""
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.exists():
        return path.resolve()
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped.resolve()
    known = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))
    raise ValueError(f"no scenario {str(name_or_path)!r} (a .toml file, or one of: {known})")


def _terrain_config(world: WorldEntry) -> TerrainConfig:
    known = {f.name for f in dataclasses.fields(TerrainConfig)}
    for key in world.terrain:
        if key == "seed":
            raise ValueError("world.terrain.seed: put the terrain seed in world.seed")
        if key not in known:
            raise ValueError(f"world.terrain.{key}: unknown terrain setting (known: {', '.join(sorted(known))})")
    try:
        return msgspec.convert(world.terrain, TerrainConfig)
    except msgspec.ValidationError as exc:
        raise ValueError(_with_value(located_message(exc, "world.terrain"), {"world": {"terrain": world.terrain}})
                         ) from exc


_STEP = re.compile(r"\.?([^.\[]+)|\[(\d+)\]")


def _with_value(message: str, table: dict[str, Any]) -> str:
    """A located message `key: reason` with the value found at `key` in the TOML table appended
    (`, got 1e+19`), unless the reason already gives it."""
    key, sep, reason = message.partition(": ")
    if not sep or re.search(r"got [^`]", reason):
        return message
    value: Any = table
    for name, index in _STEP.findall(key):
        try:
            value = value[int(index)] if index else value[name]
        except (KeyError, IndexError, TypeError, ValueError):
            return message
    if isinstance(value, dict | list):
        return message
    return f"{message} ({value!r})" if "got `" in reason else f"{message}, got {value!r}"


def _check_inside(terrain: TerrainConfig, key: str, x: float, y: float, margin: float) -> None:
    half_x, half_y = 0.5 * terrain.size_x_m - margin, 0.5 * terrain.size_y_m - margin
    x_lo, x_hi = terrain.center_x_m - half_x, terrain.center_x_m + half_x
    y_lo, y_hi = terrain.center_y_m - half_y, terrain.center_y_m + half_y
    if not (math.isfinite(x) and math.isfinite(y) and x_lo <= x <= x_hi and y_lo <= y <= y_hi):
        raise ValueError(f"{key}: ({x}, {y}) is outside the usable terrain (x in [{x_lo:g}, {x_hi:g}], "
                         f"y in [{y_lo:g}, {y_hi:g}], {margin:g} m from the edge)")


def _check_deployment(name: str, scenario_path: Path) -> Path:
    candidates = [DEPLOYMENTS_DIR / f"{name}.toml", scenario_path.parent / name, Path(name)]
    for c in candidates:
        if c.suffix == ".toml" and c.exists():
            return c.resolve()
    known = ", ".join(sorted(p.stem for p in DEPLOYMENTS_DIR.glob("*.toml")))
    raise ValueError(f"scenario.deployment: no deployment {name!r} (one of: {known}, or a .toml path)")


def parse(text: bytes | str, path: Path) -> Scenario:
    """Decode and check scenario TOML; ValueError "<file>: <key>: <reason>" when it is refused."""
    try:
        try:
            table = tomllib.loads(text.decode() if isinstance(text, bytes) else text)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"not valid TOML: {exc}") from exc
        found = non_finite(table)
        if found is not None:
            raise ValueError(f"{found[0]}: must be a finite number, got {found[1]}")
        try:
            file = msgspec.convert(table, type=ScenarioFile)
        except msgspec.ValidationError as exc:
            raise ValueError(_with_value(located_message(exc), table)) from exc
        if not PLAIN_NAME.fullmatch(file.scenario.name):
            raise ValueError(f"scenario.name: {file.scenario.name!r} is not a plain name (letters, digits, "
                             f"_ . + -, not starting with a dot): it names the output folder")
        terrain = _terrain_config(file.world)
        margin = 1.5
        _check_inside(terrain, "start", file.start.x, file.start.y, margin)
        if file.goal is not None:
            _check_inside(terrain, "goal", file.goal.x, file.goal.y, margin)
        for i, w in enumerate(file.waypoints):
            _check_inside(terrain, f"waypoints[{i}]", w.x, w.y, margin)
        if file.target is not None:
            _check_inside(terrain, "target", file.target.x, file.target.y, 0.5)
        for i, r in enumerate(file.world.rocks):
            _check_inside(terrain, f"world.rocks[{i}]", r.x, r.y, 0.0)
        faults = check_faults(file.faults)
        for f in faults:
            if f.end_s is None and f.start_s >= file.scenario.time_limit_s:
                raise ValueError(f"faults ({f.id}).start_s: {f.start_s} is after the time limit "
                                 f"{file.scenario.time_limit_s}")
        deployment = _check_deployment(file.scenario.deployment, path)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    return Scenario(path, file, terrain, faults, deployment)


def load(name_or_path: str | Path) -> Scenario:
    """Read and check a scenario given by name or path."""
    path = resolve(name_or_path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read scenario file: {exc.strerror}") from exc
    return parse(text, path)


def list_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every shipped scenario, by file name; a broken file says why."""
    rows = []
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        try:
            rows.append((path.stem, load(path).file.scenario.description))
        except ValueError as exc:
            rows.append((path.stem, f"(invalid: {exc})"))
    return rows


def check_file(path: str | Path) -> str:
    """One line saying the scenario is fine, or ValueError naming the key and the reason."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file")
    s = parse(p.read_bytes(), p)
    f = s.file
    goal = f"goal ({f.goal.x:g}, {f.goal.y:g}) +/- {f.goal.tolerance_m:g} m" if f.goal else "no goal"
    return (f"{p}: scenario {s.name!r} OK: mode {f.scenario.mode}, {f.scenario.time_limit_s:g} s, "
            f"terrain {s.terrain.size_x_m:g} x {s.terrain.size_y_m:g} m, {len(f.waypoints)} waypoints, {goal}, "
            f"{len(s.faults)} faults, deployment {s.deployment_path.stem}")


def designated_ground_z(s: Scenario, run_seed: int) -> float:
    """Height of the ground under the science target in the flight software's site frame (z = 0 at the
    rover's start), as the operators know it from the stereo images in which they picked the target.

    Without it the tracker aims at the rover's own ground height: on `target` the rock stands 0.27 m
    higher, which puts the designation box on the ground in front of the rock and the tracker follows
    that ground down the image."""
    f = s.file
    if f.target is None:
        raise ValueError(f"{s.path}: no [target] to designate")
    terrain = build_terrain(s, run_seed, with_target=False)
    return float(terrain.height_at(f.target.x, f.target.y) - terrain.height_at(f.start.x, f.start.y))


def build_terrain(s: Scenario, run_seed: int, *, with_target: bool = True) -> Terrain:
    """The scenario's world: generated terrain, cleared around the start and the route, its placed rocks
    and (unless `with_target` is False) the science target."""
    f = s.file
    terrain = Terrain(s.terrain_config(run_seed))
    clear = f.world.clear_radius_m
    if clear > 0:
        for x, y in [(f.start.x, f.start.y), *s.route()]:
            terrain.clear_area(x, y, clear)
    for rock in f.world.rocks:
        terrain.add_rock(rock.x, rock.y, rock.diameter_m, rock.height_m, albedo=rock.albedo)
    if with_target and f.target is not None:
        terrain.add_rock(f.target.x, f.target.y, f.target.diameter_m, f.target.height_m, albedo=f.target.albedo)
    return terrain


def prepare_run(name_or_path: str | Path, seed: int | None) -> PreparedRun:
    """Everything `fsw run --scenario` needs. Overrides go to the components named `sim` (the world) and
    `open_loop` (the driver); deployments that name them otherwise are free to ignore them."""
    s = load(name_or_path)
    run_seed = s.file.scenario.seed if seed is None else seed
    if run_seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {run_seed}")
    sensors = {k: v for k, v in msgspec.structs.asdict(s.file.sensors).items() if v is not None}
    f = s.file
    overrides: dict[str, dict[str, Any]] = {
        "sim": {"scenario": str(s.path), "run_seed": run_seed, "time_limit_s": f.scenario.time_limit_s, **sensors},
        "open_loop": {"start": [f.start.x, f.start.y, f.start.yaw_deg], "waypoints": [list(p) for p in s.route()],
                      "speed_m_s": f.plan.speed_m_s, "turn_rate_rad_s": f.plan.turn_rate_rad_s},
        "loc": {"start": [f.start.x, f.start.y, f.start.yaw_deg]},
        "guidance": {"start": [f.start.x, f.start.y, f.start.yaw_deg], "mode": f.scenario.mode,
                     "waypoints": [[p.x, p.y] for p in f.waypoints], "speed_m_s": f.plan.speed_m_s,
                     **({"goal": [f.goal.x, f.goal.y, f.goal.tolerance_m]} if f.goal else {}),
                     **({"target": [f.target.x, f.target.y]} if f.target else {})},
        "modes": {"initial_mode": f.scenario.mode,
                  **({"goal": [f.goal.x, f.goal.y, f.goal.tolerance_m]} if f.goal else {}),
                  **({"target": [f.target.x, f.target.y]} if f.target else {})},
        **({"tracker": {"target_xy": [f.target.x, f.target.y], "target_diameter_m": f.target.diameter_m,
                        "target_height_m": f.target.height_m,
                        "target_ground_z_m": designated_ground_z(s, run_seed)}} if f.target else {}),
    }
    return PreparedRun(s.name, run_seed, s.deployment_path, overrides, f.scenario.time_limit_s, s)


__all__ = [
    "MODES",
    "SCENARIO_DIR",
    "PreparedRun",
    "Scenario",
    "ScenarioFile",
    "build_terrain",
    "check_file",
    "designated_ground_z",
    "list_scenarios",
    "load",
    "parse",
    "prepare_run",
    "resolve",
]
