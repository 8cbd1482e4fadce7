"""Robot episode logs (harness/robot/log.py): read back with the `mcap` reader, Foxglove's
image schema, and a logger killed with SIGKILL mid-episode whose complete chunks `recover`
salvages."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from harness.robot import log


def _frame(i: int) -> np.ndarray:
    y, x = np.mgrid[0:32, 0:32]
    return np.stack([(x * 8 + i) % 256, y * 8 % 256, np.full_like(x, 128)], -1).astype(np.uint8)


def test_episode_reads_back(tmp_path):
    path = tmp_path / "ep0.mcap"
    with log.EpisodeLog(path, metadata={"manifest": {"run": {"task": "valve_pose_a"}}}) as ep:
        for t in range(5):
            ep.image("overhead", t * 100_000_000, _frame(t))
            ep.record("/joints", t * 100_000_000, {"finger_qpos": np.arange(16) * 0.1})
            ep.record("/reward", t * 100_000_000, {"reward": -0.5, "success": False,
                                                   "logit": float("nan")})
    msgs = list(log.read(path))
    assert [m[0] for m in msgs].count("/camera/overhead") == 5 and len(msgs) == 15
    assert log.metadata(path) == {"manifest": {"run": {"task": "valve_pose_a"}}}
    joints = [m for t, _, m in msgs if t == "/joints"]
    np.testing.assert_allclose(joints[0]["finger_qpos"], np.arange(16) * 0.1)
    assert [m for t, _, m in msgs if t == "/reward"][0]["logit"] == "nan"
    img = next(m for t, _, m in msgs if t == "/camera/overhead")
    assert img["format"] == "jpeg" and img["frame_id"] == "overhead"
    assert np.abs(log.decode_image(img).astype(int) - _frame(0)).mean() < 4  # JPEG, q=90
    with open(path, "rb") as f:
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    assert json.loads(schemas[log.IMAGE_SCHEMA].data)["properties"]["data"][
        "contentEncoding"] == "base64"
    with pytest.raises(ValueError, match="topic '/nope': allowed /joints"):
        log.EpisodeLog(tmp_path / "x.mcap").record("/nope", 0, {})


_WRITER = """
import sys, time, numpy as np
from harness.robot import log
ep = log.EpisodeLog(sys.argv[1], metadata={"who": "killed"}, chunk_bytes=4096)
i = 0
while True:
    ep.record("/joints", i, {"i": i, "q": np.zeros(16)})
    ep.image("palm", i, np.full((32, 32, 3), i % 256, np.uint8))
    i += 1
    if i == 300:
        print("ready", flush=True)
    time.sleep(0.001)
"""


def test_recover_salvages_a_killed_logger(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE,
                            text=True, env={**os.environ})
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    with pytest.raises(Exception):  # no summary, torn tail: the plain reader gives up
        list(log.read(path))
    out, n = log.recover(path)
    msgs = list(log.read(out))
    assert n == len(msgs) >= 2 * 300 - 200  # all but the last, unfinished 4 KiB chunk
    seq = [m["i"] for t, _, m in msgs if t == "/joints"]
    assert seq == list(range(len(seq)))  # complete, in order, nothing torn
    assert log.metadata(out) == {"who": "killed"}
