"""Terrain generation and queries: determinism, rock statistics, soil, heights, normals, edits."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from hil_sim.terrain import (
    Hill,
    Ramp,
    Rock,
    SoilType,
    Terrain,
    TerrainConfig,
    golombek_rapp_area_fraction,
    golombek_rapp_q,
)

SMALL = {"size_x_m": 20.0, "size_y_m": 16.0, "detail_size_px": 64}


def flat_config(**overrides: object) -> TerrainConfig:
    """A perfectly flat, rock-free terrain at z = 0 (all relief switched off)."""
    settings: dict[str, object] = {
        **SMALL, "relief_amplitude_m": 0.0, "ridge_amplitude_m": 0.0, "rock_abundance_k": 0.0,
        "sand_fraction": 0.0, "bedrock_fraction": 0.0,
    }
    settings.update(overrides)
    return TerrainConfig(**settings)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def rough() -> Terrain:
    return Terrain(TerrainConfig(seed=11, **SMALL))  # type: ignore[arg-type]


def test_same_seed_gives_identical_terrain(rough: Terrain) -> None:
    again = Terrain(TerrainConfig(seed=11, **SMALL))  # type: ignore[arg-type]
    assert np.array_equal(rough.heights, again.heights)
    assert np.array_equal(rough.albedo, again.albedo)
    assert np.array_equal(rough.soil, again.soil)
    assert np.array_equal(rough.detail_texture, again.detail_texture)
    assert rough.rocks == again.rocks


def test_different_seed_gives_different_terrain(rough: Terrain) -> None:
    other = Terrain(TerrainConfig(seed=12, **SMALL))  # type: ignore[arg-type]
    assert rough.heights.shape == other.heights.shape
    assert np.mean(np.abs(rough.heights - other.heights)) > 0.05
    assert rough.rocks != other.rocks


def test_grid_geometry_follows_config() -> None:
    terrain = Terrain(flat_config(center_x_m=5.0, center_y_m=-3.0, resolution_m=0.1))
    assert (terrain.nx, terrain.ny) == (201, 161)
    assert terrain.heights.shape == (161, 201)
    assert terrain.x_min == pytest.approx(-5.0) and terrain.x_max == pytest.approx(15.0)
    assert terrain.y_min == pytest.approx(-11.0) and terrain.y_max == pytest.approx(5.0)
    assert terrain.contains(0.0, 0.0) and not terrain.contains(16.0, 0.0)


def test_relief_has_gentle_and_steep_slopes() -> None:
    terrain = Terrain(TerrainConfig(seed=3, size_x_m=40.0, size_y_m=40.0, rock_abundance_k=0.0, detail_size_px=64))
    gy, gx = np.gradient(terrain.heights.astype(np.float64), terrain.resolution_m)
    slope_deg = np.degrees(np.arctan(np.hypot(gx, gy)))
    assert np.median(slope_deg) < 12.0
    assert np.percentile(slope_deg, 99) > 20.0
    assert terrain.max_height - terrain.min_height > 0.5


def test_golombek_rapp_model_values() -> None:
    assert golombek_rapp_q(0.1) == pytest.approx(1.79 + 1.52)
    assert golombek_rapp_area_fraction(0.0, 0.1) == pytest.approx(0.1)
    fractions = golombek_rapp_area_fraction(np.array([0.1, 0.5, 1.0]), 0.1)
    assert np.all(np.diff(fractions) < 0)


def test_rock_sizes_follow_golombek_rapp() -> None:
    k = 0.08
    config = TerrainConfig(
        seed=5, size_x_m=60.0, size_y_m=60.0, resolution_m=0.1, rock_abundance_k=k, sand_fraction=0.0,
        rock_min_diameter_m=0.15, rock_max_diameter_m=2.0, detail_size_px=64,
    )
    terrain = Terrain(config)
    diameters = terrain.rock_array()[:, 2]
    area = (terrain.x_max - terrain.x_min) * (terrain.y_max - terrain.y_min)
    counts = [np.sum(diameters >= d) for d in (0.15, 0.3, 0.6, 1.2)]
    assert counts[0] > 3 * counts[1] > 0
    assert counts[1] > 3 * counts[2]
    assert counts[2] > counts[3]
    q = golombek_rapp_q(k)
    for d in (0.2, 0.4, 0.8):
        measured = np.sum(np.pi / 4 * diameters[diameters >= d] ** 2) / area
        expected = k * (math.exp(-q * d) - math.exp(-q * config.rock_max_diameter_m))
        assert measured == pytest.approx(expected, rel=0.3), d


def test_rocks_are_raised_domes_of_the_listed_height() -> None:
    terrain = Terrain(flat_config())
    rock = terrain.add_rock(2.0, 1.0, diameter=0.8, height=0.35)
    assert rock == Rock(2.0, 1.0, 0.8, 0.35)
    assert terrain.height_at(2.0, 1.0) == pytest.approx(0.35, abs=1e-6)
    assert 0.0 < terrain.height_at(2.2, 1.0) < 0.35
    assert terrain.height_at(2.45, 1.0) == 0.0
    assert terrain.albedo_at(2.0, 1.0) != pytest.approx(terrain.albedo_at(5.0, 5.0), abs=1e-3)


def test_rocks_near_and_clear_area() -> None:
    terrain = Terrain(flat_config())
    terrain.add_rock(0.0, 0.0, 0.5, 0.2)
    terrain.add_rock(1.0, 0.0, 0.4, 0.2)
    terrain.add_rock(5.0, 5.0, 1.0, 0.4)
    near = terrain.rocks_near(0.9, 0.0, 0.7)
    assert [r.x for r in near] == [1.0, 0.0]
    assert terrain.rocks_near(3.0, 3.0, 0.1) == []
    revision = terrain.revision
    removed = terrain.clear_area(0.5, 0.0, 0.3)
    assert removed == 2
    assert terrain.revision > revision
    assert [r.x for r in terrain.rocks] == [5.0]
    assert np.all(terrain.heights[np.abs(terrain.heights) > 0] > 0)
    assert terrain.height_at(0.0, 0.0) == 0.0 and terrain.height_at(1.0, 0.0) == 0.0
    assert terrain.height_at(5.0, 5.0) == pytest.approx(0.4, abs=1e-6)
    assert terrain.clear_area(-5.0, -5.0, 0.5) == 0


def test_clear_area_keeps_generated_terrain_free_of_rocks(rough: Terrain) -> None:
    terrain = Terrain(TerrainConfig(seed=11, **SMALL))  # type: ignore[arg-type]
    ground_before = terrain.heights.copy()
    terrain.clear_area(0.0, 0.0, 2.0)
    assert terrain.rocks_near(0.0, 0.0, 2.0) == []
    assert len(terrain.rocks) < len(rough.rocks)
    changed = np.argwhere(terrain.heights != ground_before)
    assert np.all(terrain.heights <= ground_before + 1e-6)
    assert changed.size > 0


def test_height_at_is_bilinear_and_vectorised(rough: Terrain) -> None:
    i, j = 40, 57
    x = rough.x_min + j * rough.resolution_m
    y = rough.y_min + i * rough.resolution_m
    assert rough.height_at(x, y) == pytest.approx(float(rough.heights[i, j]), abs=1e-6)
    midpoint = rough.height_at(x + 0.5 * rough.resolution_m, y)
    assert midpoint == pytest.approx(0.5 * float(rough.heights[i, j] + rough.heights[i, j + 1]), abs=1e-6)
    xs = np.linspace(-5, 5, 12).reshape(3, 4)
    heights = rough.height_at(xs, np.zeros_like(xs))
    assert heights.shape == (3, 4)
    assert heights[1, 2] == pytest.approx(rough.height_at(float(xs[1, 2]), 0.0))
    assert rough.height_at(1e6, 0.0) == pytest.approx(rough.height_at(rough.x_max, 0.0))


def test_normal_and_slope_on_a_ramp() -> None:
    ramp = Ramp(x_m=-6.0, y_m=0.0, heading_deg=0.0, length_m=6.0, width_m=6.0, slope_deg=20.0, top_length_m=2.0)
    terrain = Terrain(flat_config(ramps=(ramp,)))
    normal = terrain.normal_at(-3.0, 0.0)
    assert np.linalg.norm(normal) == pytest.approx(1.0)
    expected = np.array([-math.sin(math.radians(20.0)), 0.0, math.cos(math.radians(20.0))])
    assert np.allclose(normal, expected, atol=1e-4)
    assert math.degrees(terrain.slope_at(-3.0, 0.0)) == pytest.approx(20.0, abs=0.01)
    assert terrain.height_at(0.0, 0.0) == pytest.approx(6.0 * math.tan(math.radians(20.0)), abs=1e-3)
    assert terrain.slope_at(-8.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    normals = terrain.normal_at(np.array([-3.0, -8.0]), np.array([0.0, 0.0]))
    assert normals.shape == (2, 3)


def test_hill_has_the_configured_steepest_slope() -> None:
    terrain = Terrain(flat_config(hills=(Hill(0.0, 0.0, radius_m=5.0, max_slope_deg=25.0),)))
    xs = np.linspace(0.0, 5.0, 501)
    slopes = np.degrees(terrain.slope_at(xs, np.zeros_like(xs)))
    assert slopes.max() == pytest.approx(25.0, abs=0.3)
    assert terrain.height_at(0.0, 0.0) == pytest.approx(2 * 5.0 * math.tan(math.radians(25.0)) / math.pi, abs=1e-3)


def test_soil_patches_and_query(rough: Terrain) -> None:
    config = TerrainConfig(seed=2, size_x_m=60.0, size_y_m=60.0, resolution_m=0.1, sand_fraction=0.2,
                           bedrock_fraction=0.15, detail_size_px=64)
    terrain = Terrain(config)
    fractions = {soil: float(np.mean(terrain.soil == soil)) for soil in SoilType}
    assert fractions[SoilType.LOOSE_SAND] == pytest.approx(0.2, abs=0.03)
    assert fractions[SoilType.BEDROCK] == pytest.approx(0.15, abs=0.03)
    sand_cells = np.argwhere(terrain.soil == SoilType.LOOSE_SAND)
    i, j = sand_cells[len(sand_cells) // 2]
    x = terrain.x_min + j * terrain.resolution_m
    y = terrain.y_min + i * terrain.resolution_m
    assert terrain.soil_at(x, y) is SoilType.LOOSE_SAND
    codes = terrain.soil_at(np.array([x, x]), np.array([y, y]))
    assert codes.dtype == np.uint8 and list(codes) == [SoilType.LOOSE_SAND] * 2
    sand_albedo = np.median(terrain.albedo[terrain.soil == SoilType.LOOSE_SAND])
    bedrock_albedo = np.median(terrain.albedo[terrain.soil == SoilType.BEDROCK])
    assert sand_albedo < bedrock_albedo
    rock_xy = terrain.rock_array()[:, :2]
    on_sand = terrain.soil_at(rock_xy[:, 0], rock_xy[:, 1]) == SoilType.LOOSE_SAND
    assert on_sand.mean() < 0.1


def test_albedo_has_texture_at_millimetre_scale(rough: Terrain) -> None:
    x = np.arange(0.0, 0.2, 0.002)
    y = np.full_like(x, 1.0)
    albedo = rough.albedo_at(x, y)
    assert np.all((albedo > 0.02) & (albedo < 0.8))
    assert np.std(np.diff(albedo)) > 1e-3
    coarse = rough.albedo_at(np.arange(-8.0, 8.0, 0.5), np.zeros(32))
    assert np.std(coarse) > 0.01


@pytest.mark.parametrize(
    ("field", "value"),
    [("size_x_m", 0.0), ("resolution_m", -0.1), ("roughness", 1.5), ("sand_fraction", 0.7),
     ("rock_abundance_k", 0.9), ("detail_size_px", 100), ("rock_max_diameter_m", 0.05)],
)
def test_invalid_config_is_rejected(field: str, value: float) -> None:
    overrides: dict[str, float] = {field: value}
    if field == "sand_fraction":
        overrides["bedrock_fraction"] = 0.5
    with pytest.raises(ValueError, match=field):
        TerrainConfig(**overrides)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [({"sand_fraction": 0.7, "bedrock_fraction": 0.5}, "got 0.7 + 0.5"),
     ({"rock_min_diameter_m": 0.5, "rock_max_diameter_m": 0.3}, "got 0.3 <= 0.5"),
     ({"size_x_m": 4.0, "size_y_m": 8.0, "resolution_m": 2.0}, "got 2.0 m, at most a quarter of 4.0 m")],
)
def test_invalid_config_messages_give_the_values(overrides: dict[str, float], expected: str) -> None:
    with pytest.raises(ValueError, match=re.escape(expected)):
        TerrainConfig(**overrides)  # type: ignore[arg-type]


def test_invalid_edits_are_rejected() -> None:
    terrain = Terrain(flat_config())
    with pytest.raises(ValueError, match="diameter"):
        terrain.add_rock(0.0, 0.0, -1.0, 0.2)
    with pytest.raises(ValueError, match="outside"):
        terrain.add_rock(100.0, 0.0, 0.5, 0.2)
    with pytest.raises(ValueError, match="radius"):
        terrain.rocks_near(0.0, 0.0, -1.0)
    with pytest.raises(ValueError, match="slope"):
        Hill(0.0, 0.0, 1.0, 80.0)


def _numpy_bilinear(terrain: Terrain, grid: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The vectorised numpy formula the point kernel replaces (clamp, cell, bilinear weights)."""
    gx, gy = terrain._grid_coords(x, y)
    j = np.minimum(gx.astype(np.int64), terrain.nx - 2)
    i = np.minimum(gy.astype(np.int64), terrain.ny - 2)
    fx, fy = gx - j, gy - i
    top = grid[i, j] * (1.0 - fx) + grid[i, j + 1] * fx
    bottom = grid[i + 1, j] * (1.0 - fx) + grid[i + 1, j + 1] * fx
    return top * (1.0 - fy) + bottom * fy


def test_point_queries_match_the_numpy_formula_bit_for_bit(rough: Terrain) -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(rough.x_min - 2.0, rough.x_max + 2.0, 500)
    y = rng.uniform(rough.y_min - 2.0, rough.y_max + 2.0, 500)
    assert np.array_equal(rough.height_at(x, y), _numpy_bilinear(rough, rough.heights, x, y))
    gx, gy = rough._grid_coords(x, y)
    expected_soil = rough.soil[np.rint(gy).astype(np.int64), np.rint(gx).astype(np.int64)]
    assert np.array_equal(rough.soil_at(x, y), expected_soil)
    assert rough.height_at(x[:1].reshape(1, 1), np.zeros((1, 1))).shape == (1, 1)


@pytest.mark.parametrize("x, y", [(math.nan, 0.0), (0.0, math.inf), (np.array([0.0, math.nan]), np.zeros(2))])
def test_point_queries_refuse_non_finite_coordinates(rough: Terrain, x: object, y: object) -> None:
    with pytest.raises(ValueError, match="must be finite"):
        rough.height_at(x, y)  # type: ignore[call-overload]
    with pytest.raises(ValueError, match="must be finite"):
        rough.soil_at(x, y)  # type: ignore[call-overload]
