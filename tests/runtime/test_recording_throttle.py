"""rerun.period_s: a node's views of one frame per period, static logs always; the graph's setting
reaches the services through the environment."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.runtime import graph as g
from stereogrid.runtime import recording
from stereogrid.runtime.graph import GraphError
from stereogrid.runtime.recording import RecordingConfig, ThrottledRecording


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


def test_the_graphs_period_reaches_each_service(tmp_path, monkeypatch):
    graph = tmp_path / "g.json5"
    graph.write_text(
        '{name: "t", rerun: {dir: "' + str(tmp_path / "rr") + '", period_s: 0.5}, '
        'services: [{id: "grid", command: ["stereogrid", "grid"]}]}'
    )
    loaded = g.load(graph)
    assert loaded.rerun_period_s == 0.5
    env = g.Supervisor(loaded, run_dir=tmp_path / "run")._env(loaded.services[0])
    assert env[recording.RERUN_PERIOD_ENV] == "0.5"
    monkeypatch.setenv(recording.RERUN_PERIOD_ENV, env[recording.RERUN_PERIOD_ENV])
    monkeypatch.setenv(recording.RERUN_ENV, env[recording.RERUN_ENV])
    assert recording.from_env().period_s == 0.5


@pytest.mark.parametrize(
    "rerun, message",
    [
        ('{dir: "x", period_s: -1}', "rerun.period_s is -1"),
        ('{dir: "x", period_s: "often"}', "rerun.period_s is 'often'"),
        ('{dir: "x", periods: 1}', "unknown setting 'periods'"),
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
