"""Hostile inputs to the command line (issue 12): one parametrised table.

Each row builds its input in a temporary folder, runs ``tnt-drake`` (in-process through
``main(argv)``, or as a subprocess where the row needs another user or environment) and
checks the exit code, exactly one ``error:`` line on stderr, no traceback, and that the
output folder was not written. A few rows expect success with a ``warning:`` line instead.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.cli.main import main
from tnt_drake.paths import MODELS_DIR, PLANNERS_DIR, REPO_ROOT, TERRAIN_DIR

MEDIUM = TERRAIN_DIR / "testbed_medium.npz"


# ---- input builders (each returns the argv after `tnt-drake`, given tmp and out) ---------------------
def _small_map(tmp: Path, heights: np.ndarray | None = None, name: str = "m.npz", res: float = 0.02,
               origin=(0.0, 0.0), meta: str | None = None, **extra) -> Path:
    h = np.zeros((40, 60), np.float32) if heights is None else heights
    fields = {"heights": h, "resolution": np.float64(res), "origin": np.asarray(origin, np.float64), **extra}
    if meta is not None:
        fields["meta"] = np.array(meta)
    path = tmp / name
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **fields)
    return path


def _wall_map(tmp: Path) -> Path:
    with np.load(MEDIUM) as d:
        h = d["heights"].copy()
        res, origin = d["resolution"], d["origin"]
    h[:, 190:200] = 5.0
    return _small_map(tmp, h, "wall.npz", float(res), origin)


def _zlib_corrupt(tmp: Path) -> Path:
    src = _small_map(tmp, np.random.default_rng(0).normal(size=(40, 60)).astype(np.float32), "src.npz")
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as zf:
        info = zf.getinfo("heights.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    for k in range(start + 20, start + 20 + 64):  # inside the deflate stream, not the headers
        data[k] ^= 0xFF
    path = tmp / "corrupt.npz"
    path.write_bytes(bytes(data))
    return path


def _bmp_bomb(tmp: Path) -> Path:
    """A 54-byte BMP header claiming 30000 x 30000 pixels at 8 bits, no pixel data."""
    w = h = 30000
    header = b"BM" + struct.pack("<IHHI", 54 + w * h, 0, 0, 54)
    header += struct.pack("<IiiHHIIiiII", 40, w, h, 1, 8, 0, w * h, 2835, 2835, 0, 0)
    path = tmp / "bomb.bmp"
    path.write_bytes(header)
    return path


def _preset(tmp: Path, text: str | bytes, name: str = "p.toml") -> Path:
    path = tmp / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def _mppi_preset(tmp: Path, **mppi) -> Path:
    body = "\n".join(f"{k} = {v}" for k, v in mppi.items())
    return _preset(tmp, f'name = "big"\ncostmap = "quasi-static"\n[mppi]\ndynamics = "kinematic"\n{body}\n')


def _refine_preset(tmp: Path, knots: str) -> Path:
    base = (PLANNERS_DIR / "tnt_mppi_drake.toml").read_text()
    assert "[refine]" in base
    return _preset(tmp, base.replace("[refine]", f"[refine]\nknots = {knots}", 1))


def _models_copy(tmp: Path, damage: str) -> Path:
    """A copy of the shipped models folder with one file damaged (its manifest unchanged)."""
    import shutil

    import torch

    folder = tmp / "models"
    shutil.copytree(MODELS_DIR, folder)
    enc = folder / "encoder.pt"
    if damage == "flip":
        data = bytearray(enc.read_bytes())
        for k in range(len(data) // 2, len(data) // 2 + 2000):
            data[k] ^= 0x55
        enc.write_bytes(bytes(data))
    elif damage == "nan":
        payload = torch.load(enc, weights_only=True)
        for v in payload["state_dict"].values():
            if v.is_floating_point():
                v.fill_(float("nan"))
        torch.save(payload, enc)
        from tnt_drake.models.checkpoints import write_manifest

        write_manifest(folder)  # checksum right, content NaN: the NaN check must catch it
    elif damage == "unlisted":
        (folder / "MANIFEST.json").write_text(json.dumps({"files": {}}))
    elif damage == "no_manifest":
        (folder / "MANIFEST.json").unlink()
    return folder


def _unknown_start_map(tmp: Path) -> Path:
    with np.load(MEDIUM) as d:
        h = d["heights"].copy()
        res, origin = d["resolution"], d["origin"]
    h[70:95, 40:70] = np.nan  # the default start (0.4, 0.652) lies in here
    return _small_map(tmp, h, "unk.npz", float(res), origin)


def _lethal_unknown_preset(tmp: Path) -> Path:
    return _preset(tmp, 'name = "strict"\ncostmap = "quasi-static"\n[unknown]\nmode = "lethal"\n')


def _plan(*extra):
    return lambda tmp, out: ["plan", *[e(tmp) if callable(e) else e for e in extra], "--out", str(out), "--quiet"]


def _generate(setting: str):
    return lambda tmp, out: ["generate", "--seed", "1", "--difficulty", "0.5", "--out", str(out / "g.npz"),
                             "--set", setting]


def _blocked_out(tmp: Path, name: str) -> Path:
    """An output folder (among the inputs, so that the table sees anything written) in which
    a folder sits where the command's file ``name`` goes."""
    (tmp / "o" / name).mkdir(parents=True)
    return tmp / "o"


def _png(tmp: Path, bits: int) -> Path:
    from PIL import Image

    px = (np.arange(100).reshape(10, 10) + 1).astype(np.uint8 if bits == 8 else np.uint16)
    Image.fromarray(px).save(tmp / f"h{bits}.png")
    return tmp / f"h{bits}.png"


def _garbage_bag(tmp: Path) -> Path:
    (tmp / "bag").mkdir()
    (tmp / "bag" / "metadata.yaml").write_text("just a string, not a bag's metadata\n")
    return tmp / "bag"


# row: id -> (argv builder, exit code, substring expected in the error line)
CASES = {
    "map_missing": (_plan(lambda t: str(t / "nope.npz")), 2, "not found"),
    "map_is_folder": (_plan(lambda t: str(t)), 2, "directory"),
    "text_named_npz": (_plan(lambda t: str(_preset(t, "hello, not a map\n", "text.npz"))), 2, "not a .npz"),
    "zlib_corrupt_npz": (_plan(lambda t: str(_zlib_corrupt(t))), 2, "corrupt"),
    "truncated_npz": (_plan(lambda t: str(_preset(t, MEDIUM.read_bytes()[:5000], "trunc.npz"))), 2, "map"),
    "missing_heights": (_plan(lambda t: str(_no_heights(t))), 2, "missing field"),
    "no_heights_field": (_plan(lambda t: str(_preset(t, b"", "empty.npz"))), 2, "not a .npz"),
    "heights_1d": (_plan(lambda t: str(_small_map(t, np.zeros(10, np.float32)))), 2, "2-D"),
    "resolution_negative": (_plan(lambda t: str(_small_map(t, res=-0.02))), 2, "resolution"),
    "resolution_nan": (_plan(lambda t: str(_small_map(t, res=float("nan")))), 2, "resolution"),
    "resolution_zero": (_plan(lambda t: str(_small_map(t, res=0.0))), 2, "resolution"),
    "origin_three_values": (_plan(lambda t: str(_small_map(t, origin=(0, 0, 0)))), 2, "origin"),
    "origin_nan": (_plan(lambda t: str(_small_map(t, origin=(float("nan"), 0)))), 2, "origin"),
    "meta_not_json": (_plan(lambda t: str(_small_map(t, meta="{not json"))), 2, "JSON"),
    "heights_inf": (_plan(lambda t: str(_small_map(t, np.full((40, 60), np.inf, np.float32)))), 2, "inf"),
    "heights_all_nan": (_plan(lambda t: str(_small_map(t, np.full((40, 60), np.nan, np.float32)))), 2, "known"),
    "object_array_npz": (_plan(lambda t: str(_pickled_npz(t))), 2, "python objects"),
    "start_not_numbers": (_plan("--start", "a,b"), 2, "comma-separated"),
    "start_one_value": (_plan("--start", "0.5"), 2, "x, y"),
    "start_four_values": (_plan("--start", "0.5,0.6,0,1"), 2, "x, y"),
    "goal_with_yaw": (_plan("--goal", "2.5,0.6,1.0"), 2, "goal must be x, y"),
    "start_nan": (_plan("--start", "nan,0.6"), 2, "finite"),
    "goal_inf": (_plan("--goal", "inf,0.6"), 2, "finite"),
    "goal_negative_is_coordinates": (_plan("--goal", "-1,0.6"), 2, "outside the map"),
    "start_negative_is_coordinates": (_plan("--start", "-0.5,-0.2"), 2, "outside the map"),
    "goal_off_map": (_plan("--goal", "50,0.6"), 2, "outside the map"),
    "start_on_wall": (_plan(lambda t: str(_wall_map(t)), "--start", "1.525,0.6"), 2, "impassable"),
    "wall_map_no_path": (_plan(lambda t: str(_wall_map(t)), "--planner", "astar"), 3, "impassable cells separate"),
    "wall_map_default_planner": (_plan(lambda t: str(_wall_map(t))), 3, "impassable cells separate"),
    "unknown_start_lethal_policy": (_plan(lambda t: str(_unknown_start_map(t)), "--planner",
                                          lambda t: str(_lethal_unknown_preset(t))), 2, "unknown"),
    "planner_unknown": (_plan("--planner", "no_such_planner"), 2, "unknown planner preset"),
    "preset_not_utf8": (_plan("--planner", lambda t: str(_preset(t, b'name = "\xff\xfe"\n'))), 2, "UTF-8"),
    "preset_bad_toml": (_plan("--planner", lambda t: str(_preset(t, "name = [\n"))), 2, "cannot read"),
    "preset_unknown_key": (_plan("--planner", lambda t: str(_preset(t, "colour = 1\n"))), 2, "unknown key"),
    "preset_costmap_bad": (_plan("--planner", lambda t: str(_preset(t, 'costmap = "magic"\n'))), 2, "costmap"),
    "preset_K_huge": (_plan("--planner", lambda t: str(_mppi_preset(t, num_samples=100000000))), 2,
                      "memory limit"),
    "preset_T_huge": (_plan("--planner", lambda t: str(_mppi_preset(t, horizon=100000000))), 2, "memory limit"),
    "preset_K_negative": (_plan("--planner", lambda t: str(_mppi_preset(t, num_samples=-5))), 2, "num_samples"),
    "preset_K_float": (_plan("--planner", lambda t: str(_mppi_preset(t, num_samples=1.5))), 2, "num_samples"),
    "preset_knots_huge": (_plan("--planner", lambda t: str(_refine_preset(t, "100000000"))), 2, "knots"),
    "map_too_big": (_plan(lambda t: str(_small_map(t, np.zeros((5000, 5000), np.float32), "big.npz"))), 2,
                    "memory limit"),
    "costmap_unknown": (_plan("--costmap", "magic"), 2, "unknown costmap"),
    "seed_not_int": (_plan("--seed", "x"), 2, "whole number"),
    "color_by_bad": (_plan("--color-by", "rainbow"), 2, "invalid choice"),
    "out_is_file": (lambda t, out: ["plan", "--out", str(_preset(t, "x", "file.txt")), "--quiet"], 2,
                    "not a folder"),
    "out_unwritable_folder": (lambda t, out: ["plan", "--out", str(_locked(t)), "--quiet"], 2, "cannot write"),
    "out_parent_unwritable": (lambda t, out: ["plan", "--out", str(_locked(t) / "a" / "b"), "--quiet"], 2,
                              "cannot create"),
    "models_not_folder": (_plan("--models", lambda t: str(t / "nope")), 2, "not a folder"),
    "models_flipped_bytes": (_plan("--planner", "tnt_mppi", "--models", lambda t: str(_models_copy(t, "flip"))), 2,
                             "encoder.pt"),
    "models_nan_weights": (_plan("--planner", "tnt_mppi", "--models", lambda t: str(_models_copy(t, "nan"))), 2,
                           "NaN"),
    "models_unlisted": (_plan("--planner", "tnt_mppi", "--models", lambda t: str(_models_copy(t, "unlisted"))), 2,
                        "not listed"),
    "models_no_manifest": (_plan("--planner", "tnt_mppi", "--models",
                                 lambda t: str(_models_copy(t, "no_manifest"))), 2, "MANIFEST.json"),
    "memory_limit_env_bad": (_plan(), 2, "TNT_DRAKE_MEMORY_LIMIT_GB"),
    "models_env_corrupt": (_plan("--planner", "tnt_mppi"), 2, "encoder.pt"),
    "import_scan_bmp_bomb": (lambda t, out: ["import-scan", str(_bmp_bomb(t)), "--out", str(out / "s.npz")], 2,
                             "pixels"),
    "import_scan_not_image": (lambda t, out: ["import-scan", str(_preset(t, "hello", "x.bmp")),
                                              "--out", str(out / "s.npz")], 2, "image"),
    "unknown_command": (lambda t, out: ["fly"], 2, "invalid choice"),
    "collect_folder_in_use": (lambda t, out: ["collect", "--minutes", "0.1", "--out", str(_held_folder(t)),
                                              "--quiet"], 2, "in use by pid"),
    # session 20's new-user review: each was a traceback, a late failure or a stray write before
    "generate_number_for_a_range": (_generate("rock_radius_m=0.05"), 2, "two finite numbers"),
    "generate_range_for_a_number": (_generate("resolution_m=[1,2]"), 2, "finite number"),
    "generate_max_height_negative": (_generate("max_height_m=-0.2"), 2, "max_height_m"),
    "export_out_under_a_file": (lambda t, out: ["export", str(_small_map(t)), "--out",
                                                str(_preset(t, "x", "file.txt") / "y.tif")], 2, "not a folder"),
    "export_storage_without_bag": (lambda t, out: ["export", str(_small_map(t)), "--out", str(out / "x.png"),
                                                   "--storage", "sqlite3"], 2, "ros2bag"),
    "export_costmap_name_with_folders": (lambda t, out: ["export-costmap", str(_small_map(t)), "--format", "nav2",
                                                         "--out", str(out), "--name", "../evil"], 2, "plain file stem"),
    "export_costmap_out_is_file": (lambda t, out: ["export-costmap", str(_small_map(t)), "--format", "nav2", "--out",
                                                   str(_preset(t, "x", "file.txt"))], 2, "not a folder"),
    "evaluate_out_is_file": (lambda t, out: ["evaluate", "--planners", "astar", "--courses", "1", "--seeds", "1",
                                             "--out", str(_preset(t, "x", "file.txt"))], 2, "not a folder"),
    "evaluate_report_only_before_any_run": (lambda t, out: ["evaluate", "--planners", "astar", "--report-only",
                                                            "--out", str(out)], 2, "no finished episodes"),
    "probe_out_not_npz": (lambda t, out: ["probe", str(_small_map(t)), "--out", str(out / "pr.txt"), "--quiet"], 2,
                          ".npz"),
    "seed_too_large": (_plan("--seed", "99999999999999999999999"), 2, "2**63"),
    "seed_negative": (_plan("--seed", "-1"), 2, "2**63"),
    "plan_file_blocked_by_a_folder": (lambda t, out: ["plan", "--planner", "astar", "--html", "--out",
                                                      str(_blocked_out(t, "plan.html")), "--quiet"], 2, "is a folder"),
    "bag_out_under_a_file": (_plan("--planner", "astar", "--bag-out", lambda t: str(_preset(t, "x", "f.txt") / "b")),
                             2, "--bag-out"),
    "bag_time_nan": (lambda t, out: ["import", str(_garbage_bag(t)), "--topic", "/map", "--time", "nan",
                                     "--out", str(out / "b.npz")], 2, "--time"),
    "bag_metadata_garbage": (lambda t, out: ["import", str(_garbage_bag(t)), "--topic", "/map",
                                             "--out", str(out / "b.npz")], 2, "cannot read bag"),
    "collect_map_hz_zero": (lambda t, out: ["collect", "--minutes", "0.05", "--map-hz", "0", "--out", str(out),
                                            "--quiet"], 2, "map_update_hz"),
    "generate_out_under_a_file": (lambda t, out: ["generate", "--seed", "1", "--difficulty", "0.3", "--out",
                                                  str(_preset(t, "x", "file.txt") / "g.npz")], 2, "not a folder"),
    "probe_map_is_a_folder": (lambda t, out: ["probe", str(_blocked_out(t, "a.npz") / "a.npz"), "--out",
                                              str(out / "p.npz"), "--quiet"], 2, "is a folder"),
    "unknown_option_points_at_the_command": (_plan("--nope"), 2, "tnt-drake plan --help"),
    "nodata_on_an_8_bit_scan": (lambda t, out: ["import", str(_png(t, 8)), "--nodata", "300", "--out",
                                                str(out / "s.npz")], 2, "8-bit scan marks unknown cells with 0"),
    "nodata_outside_16_bits": (lambda t, out: ["import", str(_png(t, 16)), "--nodata", "70000", "--out",
                                               str(out / "s.npz")], 2, "16-bit pixel value"),
    "label_threads_zero": (lambda t, out: ["label", "--data", str(t), "--threads", "0"], 2, "--threads"),
}
HOLDERS: list[subprocess.Popen] = []


def _held_folder(tmp: Path) -> Path:
    """A dataset folder whose lock another (live) process holds, as a running collector does."""
    folder = tmp / "ds"
    code = ("import sys, time; from tnt_drake.data.collect import prepare_out_dir; "
            "from tnt_drake.data.lock import acquire_folder_lock; from pathlib import Path; "
            "root = prepare_out_dir(Path(sys.argv[1])); lock = acquire_folder_lock(root); "
            "print('held', flush=True); time.sleep(120)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, text=True,
                            env=_base_env())
    HOLDERS.append(proc)
    assert proc.stdout.readline().strip() == "held"
    return folder
ENV = {"memory_limit_env_bad": {"TNT_DRAKE_MEMORY_LIMIT_GB": "lots"}}
ENV_BUILD = {"models_env_corrupt": lambda t: {"TNT_DRAKE_MODELS": str(_models_copy(t, "flip"))}}


def _locked(tmp: Path) -> Path:
    folder = tmp / "locked"
    folder.mkdir(exist_ok=True)
    return folder


def _deny_writes_under(monkeypatch, root: Path) -> None:
    """This process cannot write under ``root`` (as for another user; root bypasses modes)."""
    real = os.access

    def access(path, mode, *a, **k):
        if mode & os.W_OK and Path(path).resolve().is_relative_to(root.resolve()):
            return False
        return real(path, mode, *a, **k)

    monkeypatch.setattr(os, "access", access)


def _no_heights(tmp: Path) -> Path:
    path = tmp / "noh.npz"
    np.savez(path, resolution=0.02, origin=np.zeros(2))
    return path


def _pickled_npz(tmp: Path) -> Path:
    path = tmp / "pickled.npz"
    np.savez(path, heights=np.array([{"a": 1}], dtype=object), resolution=0.02, origin=np.zeros(2))
    return path


def _check_error(code: int, want: int, err: str, needle: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert code == want, err
    assert len(errors) == 1, err
    assert "Traceback" not in err, err
    assert needle.lower() in errors[0].lower(), errors[0]
    assert "pickle" not in errors[0].lower() or "object" in needle, errors[0]


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input(case, tmp_path, capsys, monkeypatch):
    build, want, needle = CASES[case]
    for k, v in ENV.get(case, {}).items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("TNT_DRAKE_MODELS", raising=False)
    work = tmp_path / "in"
    work.mkdir()
    out = tmp_path / "out"
    argv = build(work, out)
    for k, v in ENV_BUILD.get(case, lambda t: {})(work).items():
        monkeypatch.setenv(k, v)
    if case.startswith("out_") and "unwritable" in case:
        _deny_writes_under(monkeypatch, work / "locked")
        out = work / "locked"
    capsys.readouterr()
    before = sorted(p.relative_to(work) for p in work.rglob("*"))
    try:
        code = main(argv)
    finally:
        for proc in HOLDERS:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        holders = [proc.pid for proc in HOLDERS]
        HOLDERS.clear()
    err = capsys.readouterr().err
    _check_error(code, want, err, needle)
    if holders:
        assert f"pid {holders[0]}" in err, err
    assert sorted(p.relative_to(work) for p in work.rglob("*")) == before, f"{case} wrote into its inputs"
    assert not out.exists() or not any(out.iterdir()), f"{case} wrote {sorted(out.rglob('*'))}"


def test_table_has_forty_cases():
    assert len(CASES) + len(SUBPROCESS_CASES) >= 40


# ---- rows that need another process (another user, another environment) -------------------------------
def _run_as(uid: int | None, args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tnt_drake.cli.main", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, user=uid, timeout=300)


def _base_env(**extra) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "TNT_DRAKE_MODELS"))}
    env["PYTHONPATH"] = str(REPO_ROOT)
    env.update(extra)
    return env


SUBPROCESS_CASES: tuple[str, ...] = ()  # every row runs in-process (main(argv)); see the slow test below


def _other_user_can_run() -> bool:
    if not hasattr(os, "getuid") or os.getuid() != 0:
        return False
    try:
        res = subprocess.run([sys.executable, "-c", "import tnt_drake"], capture_output=True, user=65534,
                             env=_base_env(HOME="/nonexistent"), cwd="/", timeout=120)
    except (OSError, subprocess.SubprocessError):
        return False
    return res.returncode == 0


def test_numba_cache_goes_to_a_writable_folder(tmp_path, monkeypatch):
    """The package folder not writable and no HOME: NUMBA_CACHE_DIR is set to a per-user
    folder in the temp dir, which exists and is writable."""
    from tnt_drake import runtime

    pkg = Path(runtime.__file__).resolve().parent
    _deny_writes_under(monkeypatch, pkg)
    for k in ("NUMBA_CACHE_DIR", "HOME", "XDG_CACHE_HOME"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)
    chosen = runtime.configure_numba_cache()
    assert chosen is not None and Path(chosen).is_relative_to(tmp_path) and Path(chosen).is_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == chosen
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/elsewhere")
    assert runtime.configure_numba_cache() is None  # a user's own setting wins


@pytest.mark.slow
@pytest.mark.skipif(not _other_user_can_run(), reason="needs root and an interpreter another user can run")
def test_read_only_package_and_no_home_still_plans(tmp_path):
    """A user who can't write the package folder and has no HOME: numba's cache goes to a
    temp folder, and plan succeeds."""
    tmp_path.chmod(0o777)
    out = tmp_path / "plan"
    res = _run_as(65534, ["plan", "--planner", "astar_fine", "--out", str(out), "--quiet"],
                  _base_env(HOME="/nonexistent", TMPDIR=str(tmp_path)), tmp_path)
    assert res.returncode == 0, res.stderr
    assert (out / "trajectory.json").is_file()


# ---- valid but unusual inputs: success, with a warning where the policy says so -------------------------
def test_start_equals_goal_is_trivial_ok(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["plan", "--start", "1.0,0.6", "--goal", "1.0,0.6", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    traj = json.loads((out / "trajectory.json").read_text())
    assert traj["status"] == "ok" and len(traj["x"]) == 1
    assert traj["x"][0] == pytest.approx(1.0) and traj["y"][0] == pytest.approx(0.6)


def test_unknown_start_warned_under_high_cost(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["plan", str(_unknown_start_map(tmp_path)), "--planner", "astar_fine", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 0, err
    warns = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warns) == 1 and "unknown cell" in warns[0] and "high_cost" in warns[0]
