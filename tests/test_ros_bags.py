"""ROS 2 without ROS: grid_map / OccupancyGrid / Path conversions and real bags (sqlite3, MCAP).

The grid_map message is built here by hand from grid_map's own rules (not with the
converter under test): row index along -x, column index along -y, index (0, 0) at the
+x/+y corner, centre in info.pose, column-major data, circular-buffer start indices.
The map is asymmetric so any flipped or transposed axis fails.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from tnt_drake.cli.main import main  # noqa: E402
from tnt_drake.errors import InvalidInputError, MapFormatError  # noqa: E402
from tnt_drake.planners.trajectory import Trajectory  # noqa: E402
from tnt_drake.ros import bags, convert  # noqa: E402
from tnt_drake.terrain.elevation_map import ElevationMap  # noqa: E402
from tnt_drake.traversability.costmap import Costmap  # noqa: E402

STORE = convert.typestore()
RES = 0.1
CENTRE = (2.0, -1.0)
ROWS, COLS = 5, 3  # grid_map rows along x (0.5 m), columns along y (0.3 m)
START = (2, 1)  # circular-buffer start (outer = row, inner = column)


def value_at(x: float, y: float) -> float:
    """The asymmetric test field, a function of position only."""
    return round(10.0 * x + y, 6)


def handmade_gridmap(start: tuple[int, int] = START, row_major: bool = False, nan_at: tuple[int, int] | None = None):
    t = STORE.types
    lx, ly = ROWS * RES, COLS * RES
    buffer = np.zeros((ROWS, COLS), dtype=np.float32)
    for k in range(ROWS):  # unwrapped index (k, m) -> position, grid_map's getPositionFromIndex
        for m in range(COLS):
            x = CENTRE[0] + lx / 2 - (k + 0.5) * RES
            y = CENTRE[1] + ly / 2 - (m + 0.5) * RES
            buffer[(k + start[0]) % ROWS, (m + start[1]) % COLS] = value_at(x, y)
    if nan_at is not None:
        buffer[(nan_at[0] + start[0]) % ROWS, (nan_at[1] + start[1]) % COLS] = np.nan
    dim = t["std_msgs/msg/MultiArrayDimension"]
    if row_major:
        dims = [dim(label="row_index", size=ROWS, stride=ROWS * COLS), dim(label="column_index", size=COLS, stride=COLS)]
        data = [buffer[i, j] for i in range(ROWS) for j in range(COLS)]
    else:  # grid_map's default: column-major, dim[0] = columns
        dims = [dim(label="column_index", size=COLS, stride=ROWS * COLS), dim(label="row_index", size=ROWS, stride=ROWS)]
        data = [buffer[i, j] for j in range(COLS) for i in range(ROWS)]
    arr = t["std_msgs/msg/Float32MultiArray"](layout=t["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0),
                                              data=np.asarray(data, dtype=np.float32))
    var = t["std_msgs/msg/Float32MultiArray"](layout=arr.layout, data=np.zeros(ROWS * COLS, dtype=np.float32))
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=CENTRE[0], y=CENTRE[1], z=0.0),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
    info = t["grid_map_msgs/msg/GridMapInfo"](resolution=RES, length_x=lx, length_y=ly, pose=pose)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="odom")
    return t[convert.GRID_MAP](header=header, info=info, layers=["variance", "elevation"], basic_layers=[],
                               data=[var, arr], outer_start_index=start[0], inner_start_index=start[1])


def check_against_field(emap: ElevationMap) -> None:
    assert emap.shape == (COLS, ROWS)  # tnt rows along y, columns along x
    assert emap.resolution_m == pytest.approx(RES)
    assert emap.origin_xy == pytest.approx((CENTRE[0] - ROWS * RES / 2, CENTRE[1] - COLS * RES / 2))
    for i in range(emap.shape[0]):
        for j in range(emap.shape[1]):
            x, y = emap.cell_center(i, j)
            if not np.isnan(emap.heights[i, j]):
                assert emap.heights[i, j] == pytest.approx(value_at(float(x), float(y)), abs=1e-4), (i, j)


@pytest.mark.parametrize("row_major", [False, True])
@pytest.mark.parametrize("start", [(0, 0), START])
def test_gridmap_message_follows_grid_map_conventions(start, row_major) -> None:
    emap = convert.gridmap_to_elevation(handmade_gridmap(start, row_major))
    check_against_field(emap)
    # grid_map index (0, 0) is the +x/+y corner: the north-east cell of the tnt map
    assert emap.heights[-1, -1] == pytest.approx(value_at(CENTRE[0] + 0.2, CENTRE[1] + 0.1), abs=1e-4)
    assert emap.meta["frame_id"] == "odom" and emap.meta["layer"] == "elevation"


def test_gridmap_nan_is_unknown_and_layers_are_chosen_by_name() -> None:
    emap = convert.gridmap_to_elevation(handmade_gridmap(nan_at=(0, 0)))
    assert np.isnan(emap.heights[-1, -1]) and emap.unknown.sum() == 1
    assert np.all(convert.gridmap_to_elevation(handmade_gridmap(), "variance").heights == 0)
    with pytest.raises(MapFormatError, match="no layer 'height'"):
        convert.gridmap_to_elevation(handmade_gridmap(), "height")


def test_gridmap_rotated_or_inconsistent_is_refused() -> None:
    msg = handmade_gridmap()
    msg.info.pose.orientation.z, msg.info.pose.orientation.w = math.sin(0.2), math.cos(0.2)
    with pytest.raises(MapFormatError, match="not the identity"):
        convert.gridmap_to_elevation(msg)
    msg = handmade_gridmap()
    msg.info.length_x = 0.7
    with pytest.raises(MapFormatError, match="length_x"):
        convert.gridmap_to_elevation(msg)


def asym_map() -> ElevationMap:
    i, j = np.mgrid[0:4, 0:6]
    h = (0.1 * i + 0.01 * j).astype(np.float32)
    h[3, 0] = np.nan
    return ElevationMap(h, 0.05, (0.5, -0.25), {})


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_round_trip_by_topic_and_time(tmp_path: Path, storage: str) -> None:
    base = asym_map()
    maps = [base.with_heights(base.heights + k) for k in range(3)]
    records = [("/elevation_map", convert.GRID_MAP, (k + 1) * 1_000_000_000,
                convert.elevation_to_gridmap(STORE, {"elevation": m.heights}, m, "map", (k + 1) * 10**9,
                                             start_index=(k + 1, k)))
               for k, m in enumerate(maps)]
    records.append(("/handmade", convert.GRID_MAP, 1_500_000_000, handmade_gridmap()))
    bag = bags.write_bag(tmp_path / "bag", records, storage=storage)
    assert (bag / "metadata.yaml").is_file()
    for time_s, k in ((None, 2), (2.5, 1), (1.0, 0), (3.0, 2)):
        got = bags.read_elevation(bag, "/elevation_map", time_s=time_s)
        np.testing.assert_array_equal(got.heights, maps[k].heights)
        assert got.origin_xy == pytest.approx(base.origin_xy) and got.resolution_m == pytest.approx(0.05)
    check_against_field(bags.read_elevation(bag, "/handmade"))
    # 0.5 s is before the bag's start (1 s), so it counts from the start: 1.5 s -> the first map
    np.testing.assert_array_equal(bags.read_elevation(bag, "/elevation_map", time_s=0.5).heights, maps[0].heights)
    # 1.2 s (absolute) is before /handmade's only message at 1.5 s
    with pytest.raises(InvalidInputError, match="no message on /handmade at or before"):
        bags.read_elevation(bag, "/handmade", time_s=1.2)


def test_occupancy_grid_and_path_round_trip_through_a_bag(tmp_path: Path) -> None:
    emap = asym_map()
    cost = np.linspace(0, 1, emap.heights.size, dtype=np.float32).reshape(emap.shape)
    lethal = np.zeros(emap.shape, dtype=bool)
    lethal[0, 5] = True  # south-east corner impassable
    cmap = Costmap.on_grid_of(emap, cost, lethal, name="t")
    occ = convert.costmap_to_occupancy(STORE, cmap, emap.unknown)
    data = np.asarray(occ.data).reshape(4, 6)
    assert data[0, 5] == 100 and data[3, 0] == -1 and data[0, 0] == 0 and occ.info.width == 6
    t = np.linspace(0.0, 2.0, 5)
    traj = Trajectory("x", "ok", 1.0, 0.1, t=t, x=0.5 + t, y=0.1 * t, yaw=0.3 * t - 0.2, z=0.01 * t,
                      roll=0.05 * t, pitch=-0.04 * t)
    path_msg = convert.trajectory_to_path(STORE, traj, stamp_ns=7_000_000_000)
    bag = bags.write_bag(tmp_path / "b", [("/costmap", convert.OCCUPANCY_GRID, 1, occ),
                                          ("/plan", convert.PATH, 2, path_msg)], storage="sqlite3")
    back, unknown = bags.read_costmap(bag, "/costmap")
    assert back.origin_xy == pytest.approx(emap.origin_xy) and back.shape == emap.shape
    np.testing.assert_array_equal(unknown, emap.unknown)
    assert back.lethal[0, 5] and back.lethal[3, 0] and back.lethal.sum() == 2
    known = ~back.lethal
    np.testing.assert_allclose(back.cost[known], cmap.cost[known], atol=0.5 / 98 + 1e-6)
    got = convert.path_to_trajectory(bags.read_message(bag, "/plan").msg)
    for name in ("t", "x", "y", "yaw", "z", "roll", "pitch"):
        np.testing.assert_allclose(getattr(got, name), getattr(traj, name), atol=1e-9, err_msg=name)


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_import_plan_and_export_with_bags(tmp_path: Path, capsys) -> None:
    slope = ElevationMap(np.tile(np.linspace(0.0, 0.04, 60, dtype=np.float32), (40, 1)), 0.02, (1.0, 2.0), {})
    bag = bags.write_bag(tmp_path / "in", [("/em", convert.GRID_MAP, 5,
                                            convert.elevation_to_gridmap(STORE, {"elevation": slope.heights}, slope,
                                                                         start_index=(7, 3)))])
    code, out, err = run(capsys, "import", bag, "--topic", "/em", "--out", tmp_path / "m.npz")
    assert code == 0, err
    np.testing.assert_array_equal(ElevationMap.load(tmp_path / "m.npz").heights, slope.heights)
    # plan straight from the bag (its .mcap file names it too), and write the plan into a new bag
    mcap_file = next(bag.glob("*.mcap"))
    code, out, err = run(capsys, "plan", mcap_file, "--topic", "/em", "--planner", "astar", "--out",
                         tmp_path / "plan", "--bag-out", tmp_path / "out_bag", "--quiet")
    assert code == 0, err
    traj = json.loads((tmp_path / "plan" / "trajectory.json").read_text())
    path = convert.path_to_trajectory(bags.read_message(tmp_path / "out_bag", "/plan").msg)
    np.testing.assert_allclose(path.x, traj["x"])
    np.testing.assert_allclose(path.y, traj["y"])
    _, unknown = bags.read_costmap(tmp_path / "out_bag", "/costmap")
    assert not unknown.any()
    # export --format ros2bag then import back
    src = slope.save(tmp_path / "s.npz")
    code, out, err = run(capsys, "export", src, "--format", "ros2bag", "--out", tmp_path / "exp", "--costmap",
                         "quasi-static", "--storage", "sqlite3")
    assert code == 0, err
    back = bags.read_elevation(tmp_path / "exp", "/elevation_map")
    np.testing.assert_array_equal(back.heights, slope.heights)
    assert set(bags.read_message(tmp_path / "exp", "/elevation_map").msg.layers) == {"elevation", "cost", "class"}


def test_cli_bag_errors_exit_2(tmp_path: Path, capsys) -> None:
    emap = asym_map()
    cmap = Costmap.on_grid_of(emap, np.zeros(emap.shape), name="z")
    bag = bags.write_bag(tmp_path / "b", [("/costmap", convert.OCCUPANCY_GRID, 1,
                                           convert.costmap_to_occupancy(STORE, cmap))])
    out = tmp_path / "m.npz"
    for args, needle in ((["import", bag, "--out", out], "--topic"),
                         (["import", bag, "--topic", "/nope", "--out", out], "no topic '/nope'"),
                         (["import", bag, "--topic", "/costmap", "--out", out], "OccupancyGrid"),
                         (["import", tmp_path / "missing.mcap", "--topic", "/x", "--out", out], "not found"),
                         (["plan", bag, "--topic", "/costmap", "--out", tmp_path / "p"], "OccupancyGrid"),
                         (["export", asym_map().save(tmp_path / "a.npz"), "--format", "ros2bag", "--out", bag],
                          "exists already")):
        code, _, err = run(capsys, *args)
        assert code == 2, (args, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in err, (args, err)
        assert not out.exists() and not (tmp_path / "p").exists()
    # the Nav2 export takes an OccupancyGrid from a bag directly
    code, _, err = run(capsys, "export-costmap", bag, "--topic", "/costmap", "--format", "nav2", "--out",
                       tmp_path / "nav2", "--name", "c")
    assert code == 0, err
    assert (tmp_path / "nav2" / "c.pgm").is_file() and (tmp_path / "nav2" / "c.yaml").is_file()


def test_missing_rosbags_says_which_extra(tmp_path: Path, capsys, monkeypatch) -> None:
    import sys

    bag = bags.write_bag(tmp_path / "b", [("/em", convert.GRID_MAP, 1, handmade_gridmap())])
    monkeypatch.setitem(sys.modules, "rosbags", None)
    code, _, err = run(capsys, "import", bag, "--topic", "/em", "--out", tmp_path / "m.npz")
    assert code == 2 and "pip install 'tnt-drake[ros]'" in err and "Traceback" not in err
    assert not (tmp_path / "m.npz").exists()
