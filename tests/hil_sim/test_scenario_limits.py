"""A scenario that the simulator cannot run is refused at load (and by `fsw check`, exit 2): non-finite
numbers, sizes beyond the terrain kernels' physical bounds, names that would leave the output folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from fsw import cli
from hil_sim import scenario, terrain
from hil_sim.terrain import MAX_ROCK_DIAMETER_M, MAX_ROCK_HEIGHT_M, Hill, Ramp, Terrain, TerrainConfig

BASE = '[scenario]\nname = "limits"\n[world.terrain]\nsize_x_m = 20.0\nsize_y_m = 20.0\n'


def refused(text: str) -> str:
    with pytest.raises(ValueError) as err:
        scenario.parse(text, Path("bad.toml"))
    return str(err.value)


def test_the_base_scenario_is_valid() -> None:
    assert scenario.parse(BASE, Path("ok.toml")).name == "limits"


@pytest.mark.parametrize(("extra", "expected"), [
    ("[start]\nyaw_deg = nan\n", "bad.toml: start.yaw_deg: must be a finite number, got nan"),
    ("[goal]\nx = 1.0\ny = 1.0\ntolerance_m = inf\n", "bad.toml: goal.tolerance_m: must be a finite number, got inf"),
    ("[[faults]]\nkind = \"imu_bias_step\"\nstart_s = 1.0\nparams = { gyro_rad_s = [0.0, 0.0, -inf] }\n",
     "bad.toml: faults[0].params.gyro_rad_s[2]: must be a finite number, got -inf"),
    ("[world.sun]\nazimuth_deg = nan\n", "bad.toml: world.sun.azimuth_deg: must be a finite number, got nan"),
])
def test_non_finite_numbers_anywhere_are_refused_naming_the_key(extra: str, expected: str) -> None:
    assert refused(BASE + extra) == expected


@pytest.mark.parametrize(("extra", "expected"), [
    ("[[world.rocks]]\nx = 1.0\ny = 1.0\ndiameter_m = 1e19\nheight_m = 0.3\n",
     f"world.rocks[0].diameter_m: Expected `float` <= {MAX_ROCK_DIAMETER_M}, got 1e+19"),
    ("[[world.rocks]]\nx = 1.0\ny = 1.0\ndiameter_m = 0.5\nheight_m = 1e6\n",
     f"world.rocks[0].height_m: Expected `float` <= {MAX_ROCK_HEIGHT_M}, got 1000000.0"),
    ("[target]\nx = 1.0\ny = 1.0\ndiameter_m = 1e19\n", "target.diameter_m: Expected `float` <= "),
])
def test_rocks_beyond_the_physical_bounds_are_refused_with_the_value(extra: str, expected: str) -> None:
    message = refused(BASE + extra)
    assert message.startswith("bad.toml: ") and expected in message


@pytest.mark.parametrize(("key", "value", "expected"), [
    ("center_x_m", "1e9", "TerrainConfig.center_x_m must be a finite number in [-100000, 100000], got 1000000000.0"),
    ("rock_max_diameter_m", "1e19", "TerrainConfig.rock_max_diameter_m must be a finite number in"),
    ("relief_wavelength_m", "1e300", "TerrainConfig.relief_wavelength_m must be a finite number in"),
    ("detail_size_px", "1073741824", "TerrainConfig.detail_size_px must be a power of two in [16, 4096]"),
    ("hills", "[{ x_m = 0.0, y_m = 0.0, radius_m = 1e12, max_slope_deg = 10.0 }]", "Hill.radius_m"),
    ("ramps", "[{ x_m = 0.0, y_m = 0.0, heading_deg = 0.0, length_m = 1e12, width_m = 2.0, slope_deg = 5.0 }]",
     "Ramp.length_m"),
])
def test_terrain_settings_beyond_the_kernels_bounds_are_refused(key: str, value: str, expected: str) -> None:
    message = refused(BASE + f"{key} = {value}\n")
    assert message.startswith("bad.toml: world.terrain") and expected in message


def test_the_terrain_kernels_hold_a_rock_at_the_bounds() -> None:
    world = Terrain(TerrainConfig(size_x_m=8.0, size_y_m=8.0, resolution_m=0.1, rock_abundance_k=0.0,
                                  detail_size_px=16))
    rock = world.add_rock(0.0, 0.0, MAX_ROCK_DIAMETER_M, MAX_ROCK_HEIGHT_M)
    assert rock.diameter == MAX_ROCK_DIAMETER_M
    assert world.max_height <= MAX_ROCK_HEIGHT_M + 2.0
    with pytest.raises(ValueError, match=r"add_rock: diameter must be in \(0, 20\] m"):
        world.add_rock(0.0, 0.0, 1e19, 0.3)
    assert terrain.MAX_COORDINATE_M >= 1e4


def test_hills_and_ramps_refuse_non_finite_positions() -> None:
    with pytest.raises(ValueError, match=r"Hill\.x_m must be a finite number"):
        Hill(x_m=float("nan"), y_m=0.0, radius_m=1.0, max_slope_deg=10.0)
    with pytest.raises(ValueError, match=r"Ramp\.heading_deg must be a finite number"):
        Ramp(x_m=0.0, y_m=0.0, heading_deg=float("inf"), length_m=1.0, width_m=1.0, slope_deg=5.0)


@pytest.mark.parametrize("name", ["../escape", "a/b", ".hidden", ""])
def test_a_scenario_name_that_is_not_plain_is_refused(name: str) -> None:
    message = refused(BASE.replace('name = "limits"', f'name = "{name}"'))
    assert f"scenario.name: {name!r} is not a plain name" in message


@pytest.mark.parametrize("path", sorted(scenario.SCENARIO_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_fsw_check_accepts_every_shipped_scenario(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["check", str(path)]) == cli.EXIT_OK
    assert "OK" in capsys.readouterr().out


@pytest.mark.parametrize("extra", [
    "[start]\nyaw_deg = nan\n",
    "[[world.rocks]]\nx = 1.0\ny = 1.0\ndiameter_m = 1e19\nheight_m = 0.3\n",
], ids=["nan_yaw", "huge_rock"])
def test_fsw_check_exits_2_naming_file_key_and_value(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                     extra: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(BASE + extra)
    assert cli.main(["check", str(path)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"{path}: " in err and ("yaw_deg: must be a finite number, got nan" in err or "got 1e+19" in err)
