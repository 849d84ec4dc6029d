"""MCAP logging through the Rust ``mcap`` crate (``_core.McapWriter``) and the shared JSON schemas."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from taps_gym import _core
from taps_gym.deploy.mcaplog import SCHEMAS, TOPICS, SessionLog, attitude_quaternion, read_log
from taps_gym.errors import ConfigError

mcap_reader = pytest.importorskip("mcap.reader")


def test_writer_round_trip_with_the_python_reader(tmp_path):
    path = tmp_path / "a.mcap"
    w = _core.McapWriter(str(path), chunk_size=4096)
    a = w.add_channel("/a", "taps.A", json.dumps({"type": "object"}), {"k": "v"})
    b = w.add_channel("/b", "taps.B", json.dumps({"type": "object"}))
    assert a != b and w.add_channel("/a", "taps.A", json.dumps({"type": "object"}), {"k": "v"}) == a
    for i in range(500):
        w.write(a if i % 2 else b, 1_000 * i, json.dumps({"i": i}).encode())
    w.flush()
    assert w.messages == 500 and w.flushes >= 1 and not w.closed and w.path == str(path)
    assert w.close() == 500 and w.closed and w.close() == 0
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 500
        assert {c.topic for c in summary.channels.values()} == {"/a", "/b"}
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        msgs = [
            (ch.topic, json.loads(m.data)["i"], m.log_time)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
    assert len(msgs) == 500 and msgs[3] == ("/a", 3, 3000)


def test_writer_errors(tmp_path):
    with pytest.raises(ConfigError, match="flush_interval"):
        _core.McapWriter(str(tmp_path / "x.mcap"), flush_interval=2.0)
    with pytest.raises(ConfigError, match="chunk_size"):
        _core.McapWriter(str(tmp_path / "x.mcap"), chunk_size=10)
    with pytest.raises(OSError):
        _core.McapWriter(str(tmp_path / "missing" / "x.mcap"))
    w = _core.McapWriter(str(tmp_path / "y.mcap"))
    with pytest.raises(ConfigError, match="MCAP channel id`: 7"):
        w.write(7, 0, b"{}")
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write(1, 0, b"{}")
    with pytest.raises(ValueError, match="closed"):
        w.flush()
    with _core.McapWriter(str(tmp_path / "z.mcap")) as w2:
        w2.add_channel("/c", "c", "{}")
    assert w2.closed


def test_writer_flushes_a_chunk_at_least_every_interval(tmp_path):
    w = _core.McapWriter(str(tmp_path / "f.mcap"), flush_interval=0.05)
    c = w.add_channel("/a", "a", "{}")
    end = time.monotonic() + 0.5
    n = 0
    while time.monotonic() < end:
        w.write(c, n, b'{"x":1}')
        n += 1
        time.sleep(0.002)
    assert w.flushes >= 4, w.flushes
    w.close()


_WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from taps_gym.deploy.mcaplog import SessionLog
    log = SessionLog(sys.argv[1], "deploy", {"agent": "test"})
    k = 0
    while True:
        t = time.time_ns()
        log.body(t, k, np.zeros(17))
        log.reference(t, k, np.zeros(6))
        k += 1
        if k == 20:
            print("ready", flush=True)
        time.sleep(0.01)
    """
)


def test_sigkill_leaves_a_readable_prefix_losing_at_most_one_second(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(2.2)
        t_kill = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    data = read_log(path)
    assert data.session["kind"] == "deploy"
    body = data["/body/state"]
    assert len(body) > 100
    lost = (t_kill - data.last_time_ns()) / 1e9
    print(
        f"\nSIGKILL: {len(body)} body messages kept, the last {lost:.3f} s lost (truncated: {data.truncated})"
    )
    assert lost <= 1.0
    ticks = [m["tick"] for _, m in body]
    assert ticks == list(range(len(ticks)))  # an intact prefix, in order


def _check(schema: dict, msg: dict, where: str) -> None:
    """A small JSON-schema subset check: required keys, array lengths and item types."""
    for key in schema.get("required", []):
        assert key in msg, f"{where}: missing {key}"
    for key, sub in schema.get("properties", {}).items():
        if key not in msg:
            continue
        v = msg[key]
        types = sub.get("type")
        types = [types] if isinstance(types, str) else (types or [])
        if "array" in types:
            assert isinstance(v, list), f"{where}.{key}"
            if "minItems" in sub:
                assert sub["minItems"] <= len(v) <= sub["maxItems"], f"{where}.{key}: {len(v)} items"
            assert all(x is None or isinstance(x, (int, float)) for x in v), f"{where}.{key}"
        elif "object" in types or "properties" in sub:
            assert isinstance(v, dict), f"{where}.{key}"
            _check(sub, v, f"{where}.{key}")
        elif "string" in types and "null" not in types:
            assert isinstance(v, str), f"{where}.{key}"
            if "enum" in sub:
                assert v in sub["enum"], f"{where}.{key}: {v}"
        elif "integer" in types:
            assert isinstance(v, int), f"{where}.{key}"
        elif "boolean" in types:
            assert isinstance(v, bool), f"{where}.{key}"


def test_session_log_messages_follow_their_schemas(tmp_path):
    path = tmp_path / "s.mcap"
    log = SessionLog(path, "deploy", {"agent": "mpc", "v_max": 0.3, "nan": float("nan"), "arr": np.arange(3)})
    for k in range(5):
        t = 1_000_000_000 + k * 10_000_000
        log.body(t, k, np.r_[0.01, 0.02, -0.03, np.zeros(14)], complete=k != 2, x=np.zeros(22), y=np.zeros(6))
        log.reference(t, k, np.zeros(6))
        log.estimate(t, k, np.zeros(22), np.zeros(4))
        log.agent(t, k, np.zeros(4), np.zeros(4), np.array([np.nan, 0, 0, 0]), ok=True, compute_s=1e-4)
        log.agent(t, k, None, None, None, ok=False)
        log.supervised(t, k, "ACTIVE", "ACTIVE", "NONE", np.zeros(4), np.zeros(4), False)
        log.frame(t, "rx", 0x110, "BODY_ATTITUDE", bytes(8), 1.5)
        log.event(t, 3, "INIT->STANDBY")
        log.timing(t, k, 0.01, 0.0005, 0.0003, True)
    log.flush()
    n = log.messages
    assert log.close() == n
    data = read_log(path)
    assert not data.truncated and set(data.topics) == set(TOPICS)
    for topic, msgs in data.topics.items():
        schema = SCHEMAS[TOPICS[topic]]
        for _, m in msgs:
            _check(schema, m, topic)
    assert data.session["config"]["nan"] is None and data.session["config"]["arr"] == [0, 1, 2]
    pose = data["/attitude"][0][1]["pose"]
    assert pose["position"]["z"] == pytest.approx(0.01)
    q = pose["orientation"]
    assert q["w"] ** 2 + q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 == pytest.approx(1.0)
    assert data["/command/agent"][0][1]["v_desired"][0] is None  # NaN → null, valid JSON
    ts = data["/body/state"][1][1]["timestamp"]
    assert ts == {"sec": 1, "nsec": 10_000_000}


def test_attitude_quaternion_rotates_like_the_model():
    """θ > 0 lowers the front (x forward), φ > 0 lifts the left side (y left)."""

    def rotate(q, v):
        x, y, z, w = q
        u = np.array([x, y, z])
        return v + 2 * np.cross(u, np.cross(u, v) + w * v)

    front = rotate(attitude_quaternion(0.1, 0.0), np.array([1.0, 0, 0]))
    left = rotate(attitude_quaternion(0.0, 0.2), np.array([0, 1.0, 0]))
    assert front[2] == pytest.approx(-np.sin(0.1)) and left[2] == pytest.approx(np.sin(0.2))


def test_read_log_of_a_file_that_is_not_mcap(tmp_path: Path):
    p = tmp_path / "junk.mcap"
    p.write_bytes(b"not an mcap file at all")
    data = read_log(p)
    assert data.truncated and data.count() == 0 and data.session == {}
