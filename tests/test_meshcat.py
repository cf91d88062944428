"""Meshcat scene: terrain mesh geometry and colours, vehicle poses, the static HTML, the
localhost-only server, and a headless-Chromium render of the HTML."""

from __future__ import annotations

import base64
import ipaddress
import math
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from PIL import Image

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.params import V4W
from tnt_drake.viz import meshcat_scene as ms

# ---- fixtures: a small seeded bump field with a trajectory across it --------------------------


def bump_map(n: int = 80, res: float = 0.05, seed: int = 0) -> ElevationMap:
    rng = np.random.default_rng(seed)
    yy, xx = (np.mgrid[0:n, 0:n] + 0.5) * res
    h = np.zeros((n, n))
    for _ in range(10):
        cx, cy = rng.uniform(0, n * res, 2)
        r, a = rng.uniform(0.15, 0.5), rng.uniform(0.1, 0.35)
        h += a * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * r * r))
    h = h.astype(np.float32)
    h[-8:, :8] = np.nan  # an unknown patch in the north-west corner
    return ElevationMap(h, res, (1.0, -2.0))


def bump_costmap(emap: ElevationMap) -> Costmap:
    h = emap.heights
    cost = np.nan_to_num(np.clip(h / np.nanmax(h), 0.0, 1.0), nan=0.8)
    return Costmap.on_grid_of(emap, cost, cost > 0.9, name="height-ratio")


def arc_trajectory(emap: ElevationMap, n: int = 81) -> Trajectory:
    x0, x1, y0, y1 = emap.bounds
    s = np.linspace(0.0, 1.0, n)
    x = x0 + 0.3 + s * (x1 - x0 - 0.6)
    y = y0 + 0.3 + s * (y1 - y0 - 0.6) + 0.3 * np.sin(np.pi * s)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    return Trajectory("test", "ok", 1.0, 0.01, 8.0 * s, x, y, yaw)


def rollouts_for(traj: Trajectory, k: int = 60, t: int = 15) -> np.ndarray:
    """[k, t, 2] short fans of straight rollouts from points of the trajectory."""
    out = np.empty((k, t, 2))
    for i in range(k):
        j = (i * 7) % (len(traj) - 1)
        ang = traj.yaw[j] + (i % 5 - 2) * 0.2
        steps = 0.05 * np.arange(t)
        out[i, :, 0] = traj.x[j] + steps * np.cos(ang)
        out[i, :, 1] = traj.y[j] + steps * np.sin(ang)
    return out


# ---- decimation and mesh geometry --------------------------------------------------------------


def _n_tri(shape: tuple[int, int], stride: int) -> int:
    r = len(ms._grid_indices(shape[0], stride))
    c = len(ms._grid_indices(shape[1], stride))
    return 2 * (r - 1) * (c - 1)


@pytest.mark.parametrize("shape,max_tri", [((360, 360), 70_000), ((360, 360), 200_000), ((2, 2), 2),
                                           ((101, 37), 500), ((1000, 3), 64), ((50, 50), 10**9)])
def test_decimation_stride_is_the_smallest_within_budget(shape, max_tri):
    s = ms.decimation_stride(shape, max_tri)
    assert _n_tri(shape, s) <= max_tri
    assert s == 1 or _n_tri(shape, s - 1) > max_tri


def test_decimation_known_values_and_bad_budget():
    # 360 x 360 at full resolution is 2 * 359^2 = 257,762 triangles; stride 2 gives 2 * 180^2.
    assert _n_tri((360, 360), 1) == 257_762
    assert ms.decimation_stride((360, 360), 70_000) == 2
    assert _n_tri((360, 360), 2) == 2 * 180 * 180
    with pytest.raises(InvalidInputError, match="max_triangles"):
        ms.decimation_stride((10, 10), 1)


def test_mesh_vertices_sit_on_cell_centres_and_faces_point_up():
    emap = bump_map(n=41)
    mesh = ms.build_terrain_mesh(emap, max_triangles=2 * 13 * 13)  # forces a stride > 1
    assert mesh.stride == 4
    assert mesh.rows[0] == 0 and mesh.rows[-1] == 40 and mesh.cols[-1] == 40  # last row/col kept
    r, c = mesh.rows.size, mesh.cols.size
    assert mesh.vertices.shape == (3, r * c) and mesh.faces.shape == (3, 2 * (r - 1) * (c - 1))
    assert mesh.faces.min() == 0 and mesh.faces.max() == r * c - 1
    # Vertex (k, m) = column k * C + m is the centre of cell (rows[k], cols[m]) at its (filled) height.
    k, m = 2, 5
    v = mesh.vertices[:, k * c + m]
    x, y = emap.cell_center(mesh.rows[k], mesh.cols[m])
    assert v[0] == pytest.approx(float(x)) and v[1] == pytest.approx(float(y))
    assert v[2] == pytest.approx(float(emap.heights[mesh.rows[k], mesh.cols[m]]))
    # Every triangle is counter-clockwise seen from above (normal +z).
    p = mesh.vertices[:, mesh.faces]  # [3 coords, 3 corners, M]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    assert (e1[0] * e2[1] - e1[1] * e2[0] > 0).all()


def test_surface_z_is_exact_on_a_plane_and_at_vertices():
    n, res = 37, 0.1
    yy, xx = np.mgrid[0:n, 0:n]
    plane = lambda x, y: 0.3 * x - 0.2 * y + 1.0  # noqa: E731
    xc, yc = 2.0 + (xx + 0.5) * res, -1.0 + (yy + 0.5) * res
    emap = ElevationMap(plane(xc, yc).astype(np.float32), res, (2.0, -1.0))
    mesh = ms.build_terrain_mesh(emap, max_triangles=300)
    assert mesh.stride > 1
    rng = np.random.default_rng(3)
    px = rng.uniform(xc.min(), xc.max(), 500)
    py = rng.uniform(yc.min(), yc.max(), 500)
    np.testing.assert_allclose(mesh.surface_z(px, py), plane(px, py), atol=1e-5)
    # On a rough map the surface passes through every vertex and stays within each quad's range.
    rough = bump_map(n=30)
    mesh = ms.build_terrain_mesh(rough, max_triangles=400)
    np.testing.assert_allclose(mesh.surface_z(mesh.vertices[0], mesh.vertices[1]), mesh.vertices[2], atol=1e-6)
    z = mesh.surface_z(rng.uniform(*rough.bounds[:2], 300), rng.uniform(*rough.bounds[2:], 300))
    assert z.min() >= mesh.z_grid.min() - 1e-9 and z.max() <= mesh.z_grid.max() + 1e-9


def _lin(rgb):
    return ms._to_linear(np.atleast_2d(rgb))[:, 0]


def test_unknown_cells_are_grey_at_filled_height():
    emap = bump_map(n=40)
    mesh = ms.build_terrain_mesh(emap)
    assert mesh.stride == 1
    colors = ms.elevation_colors(mesh, emap)
    unk = mesh.unknown.ravel()
    assert unk.sum() == 64
    np.testing.assert_allclose(colors[:, unk], np.repeat(_lin(ms.UNKNOWN_RGB)[:, None], unk.sum(), axis=1))
    assert np.isfinite(mesh.vertices).all()
    # The north-west unknown block takes the nearest known height: the cell just south of it
    # is the nearest known cell of the block's southernmost, easternmost cell.
    i, j = 40 - 8, 7
    assert mesh.z_grid[i, j] == pytest.approx(float(emap.heights[i - 1, j]))
    # Known vertices follow the colormap: the lowest known height is the colormap's bottom colour.
    lowest = np.nanargmin(np.where(unk, np.nan, mesh.vertices[2]))
    np.testing.assert_allclose(colors[:, lowest], _lin(matplotlib.colormaps[ms.ELEVATION_CMAP](0.0)[:3]), atol=1e-9)


def test_cost_colours_keep_lethal_cells_through_decimation():
    emap = ElevationMap(np.zeros((21, 21), np.float32), 0.1)
    cost = np.full((21, 21), 0.2, np.float32)
    lethal = np.zeros((21, 21), bool)
    lethal[5, 6] = True  # on no sampled row or column at stride 4
    cost[13, 13] = 0.9
    cm = Costmap.on_grid_of(emap, cost, lethal)
    mesh = ms.build_terrain_mesh(emap, max_triangles=2 * 6 * 6)
    assert mesh.stride == 4 and 5 not in mesh.rows and 13 not in mesh.cols
    colors = ms.cost_colors(mesh, cm).T.reshape(mesh.rows.size, mesh.cols.size, 3)
    black = np.all(colors == 0.0, axis=-1)
    assert black.sum() >= 1 and black.sum() <= 4
    k, m = np.argwhere(black)[0]
    assert abs(mesh.rows[k] - 5) < 4 and abs(mesh.cols[m] - 6) < 4
    cmap = matplotlib.colormaps[ms.COST_CMAP]
    from tnt_drake.viz.plot import COST_CMAP_TOP

    high = np.all(np.isclose(colors, _lin(cmap(np.float32(0.9) * COST_CMAP_TOP)[:3])), axis=-1)
    assert high.sum() >= 1  # the single high-cost cell shows at a nearby vertex
    np.testing.assert_allclose(colors[0, 0], _lin(cmap(np.float32(0.2) * COST_CMAP_TOP)[:3]))


# ---- vehicle poses: REP 103 signs through Drake's RollPitchYaw -------------------------------


def _plane_map(slope_x: float, slope_y: float, n: int = 60, res: float = 0.05) -> ElevationMap:
    yy, xx = (np.mgrid[0:n, 0:n] + 0.5) * res
    return ElevationMap((slope_x * xx + slope_y * yy).astype(np.float32), res)


@pytest.mark.parametrize("heading,expect_roll,expect_pitch", [(0.0, 0.0, -1.0), (math.pi / 2, -1.0, 0.0),
                                                              (math.pi, 0.0, 1.0)])
def test_vehicle_attitude_on_a_tilted_plane(heading, expect_roll, expect_pitch):
    alpha = math.radians(12.0)
    emap = _plane_map(math.tan(alpha), 0.0)  # rises to the east
    mesh = ms.build_terrain_mesh(emap)
    traj = Trajectory("t", "ok", 0.0, 0.0, [0.0], [1.5], [1.5], [heading])
    pose = ms.vehicle_poses(mesh, traj)[0]
    # Facing east (uphill) the nose is up: negative pitch (REP 103); facing north the right
    # (east) side is higher: negative roll.
    assert pose[3] == pytest.approx(expect_roll * alpha, abs=1e-6)
    assert pose[4] == pytest.approx(expect_pitch * alpha, abs=1e-6)
    assert pose[2] == pytest.approx(math.tan(alpha) * 1.5, abs=1e-6)
    # Through Drake's RollPitchYaw the wheel contact points land on the plane.
    X = ms._pose_transform(pose)
    for bx, by in V4W.wheel_positions_body:
        p = X.multiply(np.array([bx, by, 0.0]))
        assert p[2] == pytest.approx(math.tan(alpha) * p[0], abs=1e-3)


def test_vehicle_pose_uses_trajectory_z_roll_pitch_when_given():
    mesh = ms.build_terrain_mesh(_plane_map(0.3, 0.1))
    traj = Trajectory("t", "ok", 0.0, 0.0, [0, 1], [1, 1.1], [1, 1], [0, 0], z=[5, 6], roll=[0.1, 0.2],
                      pitch=[-0.1, 0.0])
    poses = ms.vehicle_poses(mesh, traj)
    np.testing.assert_allclose(poses[:, 2:5], [[5, 0.1, -0.1], [6, 0.2, 0.0]])


# ---- HTML export --------------------------------------------------------------------------------

_DATA_URL = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)')


def _decoded_commands(html: str) -> bytes:
    """Meshcat's scene commands embedded in the page (msgpack; strings appear verbatim)."""
    return b"".join(base64.b64decode(m) for m in _DATA_URL.findall(html))


@pytest.fixture(scope="module")
def plan_inputs():
    emap = bump_map()
    traj = arc_trajectory(emap)
    return emap, bump_costmap(emap), traj, rollouts_for(traj)


@pytest.fixture(scope="module")
def html_pages(plan_inputs, tmp_path_factory):
    emap, cm, traj, rolls = plan_inputs
    out = tmp_path_factory.mktemp("html")
    pages = {}
    for mode in ms.COLOR_MODES:
        pages[mode] = ms.write_plan_html(emap, cm, traj, out / f"{mode}.html", astar_xy=traj.xy[::4] + 0.05,
                                         rollouts_xy=rolls, color_by=mode)
    return pages


def test_html_is_self_contained_and_holds_the_scene(html_pages):
    page = html_pages["traversability"]
    assert page.exists() and not list(page.parent.glob(".tmp-*"))
    size = page.stat().st_size
    assert 1e6 < size < 6e6, size
    html = page.read_text()
    # Nothing the page loads may need the network: no external scripts, styles or fetches.
    assert not re.search(r"<script[^>]*\bsrc\s*=", html, re.I)
    assert not re.search(r"<link[^>]*href\s*=\s*[\"']?(https?:)?//", html, re.I)
    assert not re.search(r"@import\s+(url\()?[\"']?(https?:)?//", html, re.I)
    fetches = re.findall(r"fetch\(\s*[\"']([^\"']{0,30})", html)
    assert fetches and all(f.startswith("data:") for f in fetches)
    cmds = _decoded_commands(html)
    for path in (*ms.TERRAIN_PATHS.values(), ms.ASTAR_PATH, ms.ROLLOUTS_PATH, ms.TRAJECTORY_PATH, ms.START_PATH,
                 ms.GOAL_PATH, f"{ms.VEHICLE_PATH}/chassis", f"{ms.VEHICLE_PATH}/wheel_4"):
        assert path.encode() in cmds, path
    assert b"set_animation" in cmds


def test_rollout_subset_and_bad_inputs(plan_inputs):
    emap, cm, traj, rolls = plan_inputs
    with ms._quiet_drake_info(), ms.PlanScene(port=0) as scene:
        with pytest.raises(InvalidInputError, match="add the terrain"):
            scene.add_trajectory(traj)
        with pytest.raises(ConfigError, match="color_by"):
            scene.add_terrain(emap, cm, color_by="slope")
        with pytest.raises(InvalidInputError, match="needs a costmap"):
            scene.add_terrain(emap, None)
        other = Costmap(cm.cost, cm.lethal, 0.1, cm.origin_xy)
        with pytest.raises(InvalidInputError, match="does not match"):
            scene.add_terrain(emap, other)
        scene.add_terrain(emap, None, color_by="elevation")
        with pytest.raises(ConfigError, match="built layers"):
            scene.set_color_by("traversability")
        assert scene.add_rollouts(rolls, max_rollouts=16) == 16
        assert scene.add_rollouts(rolls[:5], max_rollouts=16) == 5
        with pytest.raises(InvalidInputError, match=r"\[N, 2\]"):
            scene.add_rollouts(np.zeros((3, 4, 1)))
        with pytest.raises(InvalidInputError, match="non-finite"):
            scene.add_astar(np.array([[0.0, 0.0], [np.nan, 1.0]]))
        backwards = Trajectory("t", "ok", 0.0, 0.0, [1.0, 0.0], traj.x[:2], traj.y[:2], traj.yaw[:2])
        with pytest.raises(InvalidInputError, match="non-decreasing"):
            scene.add_vehicle(backwards)
    with pytest.raises(InvalidInputError, match="closed"):
        scene.static_html(Path(os.devnull))


# ---- servers: localhost only, and none left behind ---------------------------------------------

_PROC_TABLES = ("/proc/net/tcp", "/proc/net/tcp6")
needs_proc = pytest.mark.skipif(not (sys.platform.startswith("linux") and os.path.exists(_PROC_TABLES[0])),
                                reason="reading listening sockets needs Linux /proc/net/tcp")


def _decode_addr(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    raw = bytes.fromhex(hex_addr)  # the kernel prints each 32-bit word in host (little-endian) order
    return ipaddress.ip_address(b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4)))


def _listening(tables: list[str], inodes: set[str]) -> set[tuple[str, int]]:
    """(address, port) of LISTEN sockets in /proc/net/tcp-format ``tables`` whose inode is in ``inodes``."""
    out = set()
    for text in tables:
        for line in text.splitlines()[1:]:
            f = line.split()
            if len(f) >= 10 and f[3] == "0A" and f[9] in inodes:
                addr, port = f[1].split(":")
                out.add((str(_decode_addr(addr)), int(port, 16)))
    return out


def _own_listening() -> set[tuple[str, int]]:
    """Listening TCP sockets held by this process (other processes' servers are ignored)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return _listening([Path(t).read_text() for t in _PROC_TABLES if os.path.exists(t)], inodes)


@needs_proc
def test_socket_reader_sees_loopback_and_all_interfaces():
    line = "  0: 00000000:1B58 00000000:0000 0A 00000000:00000000 00:00000000 00000000  0  0 4242 1 0 100 0 0 10 0"
    assert _listening(["header\n" + line], {"4242"}) == {("0.0.0.0", 7000)}
    with socket.socket() as s:  # a real loopback listener of ours is found, with its port
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert ("127.0.0.1", s.getsockname()[1]) in _own_listening()


@needs_proc
def test_meshcat_listens_on_localhost_only():
    with ms._quiet_drake_info(), ms.PlanScene(port=0) as scene:
        url = scene.web_url
        assert url.startswith(("http://localhost:", "http://127.0.0.1:")), url
        port = int(url.rsplit(":", 1)[1].strip("/"))
        bound = {addr for addr, p in _own_listening() if p == port}
        assert bound, f"no listening socket of ours on port {port}"
        assert all(ipaddress.ip_address(a).is_loopback for a in bound), bound


@needs_proc
def test_write_plan_html_leaves_no_server_running(plan_inputs, tmp_path):
    emap, cm, traj, _ = plan_inputs
    before = _own_listening()
    ms.write_plan_html(emap, cm, traj, tmp_path / "plan.html", color_by="elevation")
    assert _own_listening() == before


# ---- render the HTML in headless Chromium ------------------------------------------------------

# Software WebGL (SwiftShader) explicitly: Chromium's automatic fallback to it is deprecated.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                  "--use-angle=swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--window-size=800,600",
                  "--virtual-time-budget=4000")


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        if found := shutil.which(name):
            return found
    return "/usr/bin/chromium" if os.access("/usr/bin/chromium", os.X_OK) else None


def _render(html: Path, tmp_path: Path) -> np.ndarray:
    exe = _chromium()
    if exe is None:
        pytest.skip("headless Chromium not found (install Debian's `chromium` package; CI does)")
    png = tmp_path / f"{html.stem}.png"
    cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / ('profile-' + html.stem)}", f"--screenshot={png}",
           html.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ, "HOME": str(tmp_path)})
    assert png.exists(), f"chromium wrote no screenshot (rc {proc.returncode}): {proc.stderr[-2000:]}"
    return np.asarray(Image.open(png).convert("RGB"))


def _hue_bands(img: np.ndarray) -> tuple[float, dict[str, float]]:
    """Fraction of saturated pixels, and the share of them in hue bands (lighting keeps hue)."""
    hsv = np.asarray(Image.fromarray(img).convert("HSV"), dtype=float).reshape(-1, 3) / 255.0
    sat = (hsv[:, 1] > 0.35) & (hsv[:, 2] > 0.15)
    hue = hsv[sat, 0]
    n = max(int(sat.sum()), 1)
    return float(sat.mean()), {
        "green": float(((hue > 0.25) & (hue < 0.45)).sum() / n),  # terrain colormap's mid heights
        "green_blue": float(((hue > 0.25) & (hue < 0.70)).sum() / n),  # its lower half (blue to green)
        "magenta": float(((hue > 0.72) & (hue < 0.95)).sum() / n),  # magma's mid costs
    }


def _n_colours(img: np.ndarray) -> int:
    return int(np.unique(img.reshape(-1, 3), axis=0).shape[0])


@pytest.mark.parametrize("mode", ms.COLOR_MODES)
def test_rendered_html_shows_the_terrain_colormap(html_pages, tmp_path, mode):
    img = _render(html_pages[mode], tmp_path)
    assert img.shape == (600, 800, 3)
    sat, bands = _hue_bands(img)
    # An empty Meshcat page (grey background and grid) renders with std ~37 but only ~560
    # distinct colours and ~0.05 % saturated pixels, so it fails these; a page whose WebGL
    # failed shows that background or nothing.
    assert _n_colours(img) > 5000 and sat > 0.05, (mode, _n_colours(img), sat)
    # The visible layer's colormap shows, the hidden one's does not (checks the toggle too).
    if mode == "elevation":
        assert bands["green"] > 0.08 and bands["green_blue"] > 0.4 and bands["magenta"] < 0.02, (mode, bands)
    else:
        assert bands["magenta"] > 0.15 and bands["green"] < 0.05, (mode, bands)


def test_plan_html_has_a_true_class_legend(tmp_path):
    h = np.zeros((30, 40), np.float32)
    h[:, 20:22] = 1.0  # a wall: impassable
    h[0:5, 0:8] = np.nan
    emap = ElevationMap(h, 0.02)
    from tnt_drake.traversability.registry import build_costmap

    cm = build_costmap("quasi-static", emap)
    page = ms.write_plan_html(emap, cm, None, tmp_path / "p.html").read_text()
    assert 'id="tnt-legend"' in page
    assert f"impassable: {cm.impassable.mean():.1%}" in page and f"unknown: {cm.unknown.mean():.1%}" in page
    assert cm.impassable.any() and cm.unknown.any()
