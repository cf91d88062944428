"""MCAP logs of closed-loop episodes: written by `evaluate --record`, read back with the mcap reader."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("rosbags")

from mcap.reader import make_reader  # noqa: E402

from tnt_drake.cli.main import main as cli_main  # noqa: E402
from tnt_drake.eval.courses import Course  # noqa: E402
from tnt_drake.eval.recording import COMMAND_DEF, COMMAND_MSG  # noqa: E402
from tnt_drake.ros import convert  # noqa: E402
from tnt_drake.vehicle.params import V4W  # noqa: E402


def read_mcap(path):
    from rosbags.typesys import get_types_from_msg

    store = convert.typestore()
    store.register(get_types_from_msg(COMMAND_DEF, COMMAND_MSG))
    msgs: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            msgs.setdefault(channel.topic, []).append(
                (message.log_time, store.deserialize_cdr(message.data, schema.name)))
        header = reader.get_header()
    return header, schemas, msgs


def test_evaluate_record_writes_one_readable_mcap_per_episode(tmp_path, capsys):
    out = tmp_path / "ev"
    args = ["evaluate", "--planners", "astar", "--courses", "1", "--seeds", "1", "--timeout-s", "1.5", "--out",
            str(out), "--no-plots", "--record"]
    assert cli_main(args) == 0, capsys.readouterr().err
    episode = json.loads(next((out / "episodes").glob("astar__c000-*.json")).read_text())
    files = sorted((out / "recordings").glob("*.mcap"))
    assert [f.stem for f in files] == [f"astar__{episode['course']['course_id']}__r0"]
    assert not list((out / "recordings").glob(".tmp-*"))
    header, schemas, msgs = read_mcap(files[0])
    assert header.profile == "ros2"
    assert {s.name for s in schemas.values()} >= {convert.GRID_MAP, convert.OCCUPANCY_GRID, convert.PATH,
                                                  "geometry_msgs/msg/PoseStamped", COMMAND_MSG,
                                                  "rcl_interfaces/msg/Log"}
    assert set(msgs) >= {"/world_map", "/map", "/costmap", "/plan", "/pose", "/cmd", "/events"}
    # one pose and one command per control tick, equal to the episode record
    poses = episode["pose"][1:]
    assert len(msgs["/pose"]) == len(poses) == len(msgs["/cmd"]) == len(episode["cmd"])
    for (t_ns, ps), pose, t in zip(msgs["/pose"], poses, episode["t"][1:], strict=True):
        assert t_ns == round(t * 1e9)
        assert ps.header.frame_id == "map"
        assert [ps.pose.position.x, ps.pose.position.y, ps.pose.position.z] == pytest.approx(pose[:3])
        yaw = np.arctan2(2 * (ps.pose.orientation.w * ps.pose.orientation.z + ps.pose.orientation.x *
                              ps.pose.orientation.y), 1 - 2 * (ps.pose.orientation.y ** 2 + ps.pose.orientation.z ** 2))
        assert yaw == pytest.approx(np.arctan2(np.sin(pose[5]), np.cos(pose[5])), abs=1e-9)
    for (_t, cmd), (thr, steer) in zip(msgs["/cmd"], episode["cmd"], strict=True):
        assert (cmd.throttle, cmd.steering) == pytest.approx((thr, steer))
        assert cmd.speed_mps == pytest.approx(thr * V4W.max_speed_mps)
        assert cmd.steer_rad == pytest.approx(steer * V4W.max_steer_rad)
    # one map, costmap and guide per map update; the costmap has the local map's grid
    assert len(msgs["/map"]) == len(msgs["/costmap"]) == len(episode["maps"]["ready_tick"])
    local = convert.gridmap_to_elevation(msgs["/map"][0][1])
    costmap, _unknown = convert.occupancy_to_costmap(msgs["/costmap"][0][1])
    assert costmap.shape == local.shape and costmap.origin_xy == pytest.approx(local.origin_xy)
    world = convert.gridmap_to_elevation(msgs["/world_map"][0][1])
    course_map = Course.from_dict(episode["course"]).load_map()
    np.testing.assert_array_equal(world.heights, course_map.heights)
    assert world.origin_xy == pytest.approx(course_map.origin_xy)
    # events: the start and the outcome, last
    first, last = msgs["/events"][0][1].msg, msgs["/events"][-1][1].msg
    assert first.startswith("start: planner=astar") and last.startswith(f"{episode['outcome']}:")


def test_record_needs_the_ros_extra(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "mcap", None)
    code = cli_main(["evaluate", "--planners", "astar", "--courses", "1", "--out", str(tmp_path / "ev"), "--record"])
    err = capsys.readouterr().err
    assert code == 2 and "pip install 'tnt-drake[ros]'" in err and "Traceback" not in err
    assert not list((tmp_path / "ev").glob("episodes/*.json"))


def test_recording_only_watches(tmp_path):
    """The same episode with and without a recorder: identical poses and commands."""
    from tnt_drake.eval import closed_loop as cl
    from tnt_drake.eval.recording import McapEpisodeRecorder

    course = Course("flat", "testbed_easy", None, None, (0.4, 0.652, 0.0), (2.7, 0.652))
    config = cl.ClosedLoopConfig(timeout_s=1.0, latency=False)  # no timing in the loop: deterministic
    plain = cl.run_episode("astar", course, config, seed=3)
    with McapEpisodeRecorder(tmp_path / "e.mcap") as rec:
        recorded = cl.run_episode("astar", course, config, seed=3, recorder=rec)
    assert recorded["pose"] == plain["pose"] and recorded["cmd"] == plain["cmd"]
    _, _, msgs = read_mcap(tmp_path / "e.mcap")
    assert len(msgs["/pose"]) == len(plain["pose"]) - 1
