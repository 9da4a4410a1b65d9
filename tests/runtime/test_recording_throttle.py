"""rerun.period_s: a node's views of one frame per period, static logs always; rerun.rotate_s: a
new file part per period, each with the static logs; the graph's settings reach the services
through the environment."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.runtime import graph as g
from stereogrid.runtime import recording
from stereogrid.runtime.graph import GraphError
from stereogrid.runtime.recording import RecordingConfig, RotatingRecording, ThrottledRecording


def test_one_frame_per_period_is_kept_and_static_logs_always(tmp_path, monkeypatch):
    import rerun as rr

    path = tmp_path / "t.rrd"
    rec = recording.open_recording(RecordingConfig("file", str(path), period_s=1.0))
    assert isinstance(rec, ThrottledRecording)
    now = [100.0]
    rec._clock = lambda: now[0]
    rec.log("world/static_box", rr.Boxes3D(half_sizes=[[1, 1, 1]]), static=True)
    for i in range(10):  # frames 0.3 s apart: 0, 4 and 8 are kept (0.0, 1.2, 2.4 s)
        recording.set_time(rec, 1_000_000_000 * i, i)
        rec.log(f"frame/{i}", rr.Points3D(np.zeros((1, 3))))
        if i == 5:
            rec.log("world/late_static", rr.Boxes3D(half_sizes=[[1, 1, 1]]), static=True)
        now[0] += 0.3
    assert rec.dropped_frames == 7
    rec.flush()
    rec.disconnect()
    _, paths = recording.rrd_contents(path)
    frames = sorted(int(p.split("/")[2]) for p in paths if p.startswith("/frame/"))
    assert frames == [0, 4, 8]
    assert {"/world/static_box", "/world/late_static"} <= paths


def test_period_zero_is_the_plain_stream(tmp_path):
    rec = recording.open_recording(RecordingConfig("file", str(tmp_path / "p.rrd")))
    assert not isinstance(rec, ThrottledRecording)
    rec.disconnect()


def test_parts_rotate_at_a_frames_start_and_each_holds_the_static_logs(tmp_path):
    import rerun as rr

    path = tmp_path / "camera.rrd"
    rec = recording.open_recording(
        RecordingConfig("file", str(path), recording_id="r1", rotate_s=1.0)
    )
    assert isinstance(rec, RotatingRecording)
    now = [0.0]
    rec._clock = lambda: now[0]
    rec._opened_at = 0.0
    rec.log("world/truth", rr.Boxes3D(half_sizes=[[1, 1, 1]]), static=True)
    for i in range(6):  # frames 0.4 s apart: parts start at frames 3 (1.2 s) and 6 would
        recording.set_time(rec, 1_000_000_000 * i, i)
        rec.log(f"frame/{i}", rr.Points3D(np.zeros((1, 3))))
        now[0] += 0.4
    assert rec.part == 1
    rec.flush()
    rec.disconnect()
    part1 = tmp_path / "camera.1.rrd"
    assert sorted(p.name for p in tmp_path.glob("*.rrd")) == ["camera.1.rrd", "camera.rrd"]
    ids0, paths0 = recording.rrd_contents(path)
    ids1, paths1 = recording.rrd_contents(part1)
    assert ids0 == ids1 and ids0  # one recording: merged as one
    frames = [sorted(int(p.split("/")[2]) for p in ps if p.startswith("/frame/"))
              for ps in (paths0, paths1)]  # fmt: skip
    assert frames == [[0, 1, 2], [3, 4, 5]]
    assert "/world/truth" in paths0 and "/world/truth" in paths1
    merged = recording.merge_rrd([path, part1], tmp_path / "all.rrd")
    _, paths = recording.rrd_contents(merged)
    assert {f"/frame/{i}" for i in range(6)} <= paths


def test_throttle_and_rotation_together(tmp_path):
    rec = recording.open_recording(
        RecordingConfig("file", str(tmp_path / "s.rrd"), period_s=0.5, rotate_s=60.0)
    )
    assert isinstance(rec, ThrottledRecording) and isinstance(rec._rec, RotatingRecording)
    rec.disconnect()


def test_the_graphs_period_and_rotation_reach_each_service(tmp_path, monkeypatch):
    graph = tmp_path / "g.json5"
    graph.write_text(
        '{name: "t", rerun: {dir: "' + str(tmp_path / "rr") + '", period_s: 0.5, rotate_s: 300}, '
        'services: [{id: "grid", command: ["stereogrid", "grid"]}]}'
    )
    loaded = g.load(graph)
    assert loaded.rerun_period_s == 0.5 and loaded.rerun_rotate_s == 300.0
    env = g.Supervisor(loaded, run_dir=tmp_path / "run")._env(loaded.services[0])
    assert env[recording.RERUN_PERIOD_ENV] == "0.5"
    assert env[recording.RERUN_ROTATE_ENV] == "300.0"
    for name in (recording.RERUN_PERIOD_ENV, recording.RERUN_ROTATE_ENV, recording.RERUN_ENV):
        monkeypatch.setenv(name, env[name])
    config = recording.from_env()
    assert (config.period_s, config.rotate_s) == (0.5, 300.0)


@pytest.mark.parametrize(
    "rerun, message",
    [
        ('{dir: "x", period_s: -1}', "rerun.period_s is -1"),
        ('{dir: "x", period_s: "often"}', "rerun.period_s is 'often'"),
        ('{dir: "x", periods: 1}', "unknown setting 'periods'"),
        ('{dir: "x", rotate_s: -5}', "rerun.rotate_s is -5"),
    ],
)
def test_a_bad_period_is_refused_with_a_sentence(tmp_path, rerun, message):
    graph = tmp_path / "g.json5"
    graph.write_text(
        '{name: "t", rerun: '
        + rerun
        + ', services: [{id: "grid", command: ["stereogrid", "grid"]}]}'
    )
    with pytest.raises(GraphError, match=message):
        g.load(graph)
