"""The viewer path of ``cjik teleop``: 2 s in MuJoCo's passive viewer under a virtual X server
(Xvfb, installed by .ci/run), and a non-blank screenshot at the end."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import require_system

from cjik.teleop.devices import write_device_csv


@pytest.fixture
def display():
    """A private Xvfb display (no TCP listener), stopped after the test."""
    xvfb = shutil.which("Xvfb")
    require_system(xvfb is not None, "Xvfb is missing (Debian: apt-get install xvfb xauth)")
    read, write = os.pipe()
    server = subprocess.Popen(
        [xvfb, "-displayfd", str(write), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    try:
        with os.fdopen(read) as f:
            number = f.readline().strip()  # Xvfb writes its display number when ready
        assert number.isdigit(), "Xvfb did not start"
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_teleop_in_the_viewer_writes_a_screenshot(display, offscreen_gl, tmp_path):
    from matplotlib.image import imread

    rows = np.array([[t, 0.01, 0, 0, 0, 0, 0, 1] for t in np.linspace(0.0, 1.0, 21)])
    device = write_device_csv(tmp_path / "op.csv", rows)
    shot = tmp_path / "shot.png"  # (kept in /tmp/cjik-viewer-shot.png to look at)
    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "teleop", "paper_sine_x", "--device", str(device),
         "--duration", "2", "--screenshot", str(shot), "--out", str(tmp_path / "out")],
        env={**os.environ, "DISPLAY": display},
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    steps = next(line for line in done.stdout.splitlines() if "steps: following" in line)
    assert "halting" in steps and "idle" in steps
    assert "stale command" in done.stdout  # (the summary names why the arm stopped)
    pixels = imread(shot)
    assert pixels.shape[0] > 100 and float(np.std(pixels[..., :3])) > 0.05
    # the operator's status is written on it: a dark panel at the top left, with text
    panel = pixels[10:150, 10:300, :3]
    assert float(panel.mean()) < float(pixels[..., :3].mean())
    assert float(np.std(panel)) > 0.1
    assert (tmp_path / "out" / "metrics.json").is_file()
