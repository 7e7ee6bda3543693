"""The operator's console (``cjik console``): its inputs as a device, who may drive, the
server's token and messages, and the page in headless Chromium driven as a person would:
keys held and released, the deadman held on the page, a second page, the screenshot; and a
contact (a push on the inserted link, a bridge's contact status) shown by both backends and
on the page, and the page's Reset resuming from its hold."""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from conftest import require_system

from cjik.exceptions import InvalidInputError

pytest.importorskip("websockets")
pytest.importorskip("mujoco")

from cjik.console.operator import ConsoleInput, ControlDesk, InputState  # noqa: E402

TOKEN = "console-test-token"


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _state(keys=(), deadman=True, linear=0.01, angular=0.05, frame="world") -> InputState:
    return InputState.parse({"keys": list(keys), "deadman": deadman, "linear": linear,
                             "angular": angular, "frame": frame})  # fmt: skip


def test_held_keys_make_the_twist_and_a_silent_page_releases_everything():
    clock = Clock()
    device = ConsoleInput(clock=clock)
    device.update(_state(["KeyW", "KeyA", "KeyU"], linear=0.02, angular=0.1))
    reading = device.read(1.0)
    assert reading.deadman
    assert np.allclose(reading.twist, [0.02, 0.02, 0, 0, 0, 0.1])
    device.update(_state(["KeyW", "KeyS"]))  # opposite keys cancel
    assert np.allclose(device.read(1.0).twist, 0.0)
    clock.now = 0.249
    assert device.read(1.1).deadman
    clock.now = 0.251  # older than input_timeout: the page is no longer holding anything
    reading = device.read(1.2)
    assert not reading.deadman and np.allclose(reading.twist, 0.0)


def test_the_emergency_stop_latches_until_reset():
    clock = Clock()
    device = ConsoleInput(clock=clock)
    device.update(_state(["KeyR"]))
    device.emergency_stop()
    device.update(_state(["KeyR"]))  # holding the deadman again does not clear it
    assert not device.read(0.0).deadman
    device.reset_stop()
    assert device.read(0.0).deadman


@pytest.mark.parametrize(
    "message, match",
    [
        ({"keys": ["KeyQ"]}, "unknown jog keys"),
        ({"keys": "KeyW"}, "list"),
        ({"deadman": 1}, "deadman"),
        ({"frame": "base"}, "unknown frame"),
        ({"linear": 1.0}, r"linear must be in \[0, 0.05\]"),
        ({"angular": float("nan")}, "finite"),
        ({"linear": True}, "finite number"),
    ],
)
def test_malformed_inputs_are_refused(message, match):
    with pytest.raises(InvalidInputError, match=match):
        InputState.parse(message)


def test_one_page_holds_control_at_a_time():
    desk = ControlDesk()
    assert desk.join("a") and not desk.join("b")
    assert not desk.take("b")
    assert desk.hand_over("a") and desk.holder is None
    assert desk.take("b") and not desk.holds("a")
    assert desk.leave("b") and desk.holder is None


# -- the server with the simulated robot ----------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def console():
    """``cjik console paper_sine_x --sim`` as a person starts it, on a free loopback port."""
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cjik.cli", "console", "paper_sine_x", "--sim", "--port",
         str(port), "--token", TOKEN, "--duration", "240"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = proc.stdout.readline()
    assert line == f"console: http://127.0.0.1:{port}/?token={TOKEN}\n", (line, proc.stderr.read())
    yield port, proc
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0
    assert "cjik console: ended" in out


def _get(port: int, path: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _status(port: int) -> dict:
    code, body = _get(port, f"/api/status?token={TOKEN}")
    assert code == 200
    return json.loads(body, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))


def test_the_page_its_api_and_its_connection_need_the_token(console):
    port, _ = console
    for path in ("/", "/api/status", "/api/scene", "/static/console.js", "/ws"):
        assert _get(port, path)[0] == 403, path
        assert _get(port, path + ("&" if "?" in path else "?") + "token=wrong")[0] == 403
    code, page = _get(port, f"/?token={TOKEN}")
    assert code == 200 and b"Hold to enable" in page
    code, scene = _get(port, f"/api/scene?token={TOKEN}")
    geoms = json.loads(scene)["geoms"]
    assert any(g["name"].startswith("hole") or "plate" in g["name"] for g in geoms), geoms[:3]
    assert _status(port)["state"] == "idle"

    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    async def refused() -> int:
        try:
            async with connect(f"ws://127.0.0.1:{port}/ws"):
                return 101
        except InvalidStatus as exc:
            return exc.response.status_code

    assert asyncio.run(refused()) == 403


def test_a_second_page_is_view_only_until_control_is_handed_over(console):
    port, _ = console
    from websockets.asyncio.client import connect

    async def session() -> list[str]:
        seen = []
        url = f"ws://127.0.0.1:{port}/ws?token={TOKEN}"
        async with connect(url) as first, connect(url) as second:

            async def control(ws):
                while True:
                    m = json.loads(await ws.recv())
                    if m["type"] == "control":
                        return m

            assert (await control(first))["holder"]
            m = await control(second)
            while m["holder"] or m["free"]:  # (the first page's join may arrive first)
                m = await control(second)
            seen.append("second view-only")
            # the view-only page's deadman and keys move nothing
            for _ in range(10):
                await second.send(json.dumps({"type": "input", "keys": ["KeyW"], "deadman": True}))
                await asyncio.sleep(0.05)
            seen.append(_status(port)["state"])
            await first.send(json.dumps({"type": "handover"}))
            m = await control(second)
            while not m["free"]:
                m = await control(second)
            await second.send(json.dumps({"type": "take"}))
            m = await control(second)
            while not m["holder"]:
                m = await control(second)
            seen.append("second holds")
            await second.send("not json")
            m = json.loads(await second.recv())
            while m["type"] != "error":
                m = json.loads(await second.recv())
            seen.append(m["message"][:8])
        return seen

    assert asyncio.run(session()) == ["second view-only", "idle", "second holds", "not JSON"]


def test_held_inputs_command_and_a_release_or_a_lost_connection_halts(console):
    """The server's handlers with synthetic page messages: the held deadman and KeyD move
    the arm along −y, a release halts it, a connection lost while holding halts it, and a
    pose target 1 cm along +x is reached."""
    port, _ = console
    from websockets.asyncio.client import connect

    url = f"ws://127.0.0.1:{port}/ws?token={TOKEN}"

    async def hold(ws, keys, seconds, deadman=True):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            await ws.send(json.dumps({"type": "input", "keys": keys, "deadman": deadman}))
            await asyncio.sleep(0.05)

    async def session() -> dict:
        out = {}
        async with connect(url) as ws:
            start = np.array(_status(port)["ee_position"])
            await hold(ws, ["KeyD"], 1.5)
            out["held"] = _status(port)
            out["moved"] = np.array(out["held"]["ee_position"]) - start
            await hold(ws, [], 0.5, deadman=False)
            out["released"] = _status(port)
        async with connect(url) as ws:  # (the controlling page left: the next one holds)
            await hold(ws, ["KeyD"], 1.0)
            out["before_loss"] = _status(port)
        await asyncio.sleep(0.5)  # the connection is gone: the server released everything
        out["lost"] = _status(port)
        async with connect(url) as ws:
            target = _status(port)["markers"]["target"]
            goal = np.array(target["position"]) + [0.01, 0.0, 0.0]
            start = np.array(_status(port)["ee_position"])
            end = time.monotonic() + 2.5
            while time.monotonic() < end:
                await ws.send(json.dumps({"type": "input", "keys": [], "deadman": True}))
                await ws.send(json.dumps({"type": "target", "position": goal.tolist(),
                                          "quaternion": target["quaternion"]}))  # fmt: skip
                await asyncio.sleep(0.05)
            out["target_moved"] = np.array(_status(port)["ee_position"]) - start
            await hold(ws, [], 0.5, deadman=False)
        return out

    out = asyncio.run(session())
    assert out["held"]["state"] == "following" and out["held"]["jog"] == ["KeyD"]
    assert out["moved"][1] < -0.008 and abs(out["moved"][0]) < 5e-4, out["moved"]
    assert out["released"]["state"] == "idle" and out["released"]["speed"] == 0.0
    assert out["before_loss"]["state"] == "following"
    assert out["lost"]["state"] == "idle" and not out["lost"]["deadman"]
    # the pose target 1 cm along +x: reached to 0.5 mm (the pose law's convergence)
    assert abs(out["target_moved"][0] - 0.01) < 5e-4 and abs(out["target_moved"][1]) < 5e-4


# -- the page in a browser, as a person drives it -------------------------------------------
@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver")
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    require_system(
        chromium is not None and driver is not None,
        "Chromium and its driver are missing (Debian: apt-get install chromium chromium-driver)",
    )
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking", "--disable-sync",
                 "--disable-component-update", "--window-size=1100,760",
                 "--enable-unsafe-swiftshader"):  # fmt: skip
        options.add_argument(flag)
    options.binary_location = chromium
    made = webdriver.Chrome(service=Service(driver), options=options)
    yield made
    made.quit()


def _wait(port, predicate, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = _status(port)
        if predicate(s):
            return s
        time.sleep(0.02)
    return _status(port)


def test_a_held_key_moves_the_arm_while_held_and_release_halts_it(console, browser, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    port, _ = console
    browser.get(f"http://127.0.0.1:{port}/?token={TOKEN}")
    assert _wait(port, lambda s: True)
    time.sleep(1.5)  # the page connects and draws
    assert browser.find_element("id", "control").text == "you hold control"
    assert browser.execute_script("return document.querySelector('#view canvas') !== null")
    start = 1e3 * np.array(_status(port)["ee_position"])

    # keys other than the jog keys change nothing (no rendering or state shortcuts), and
    # Space is the deadman only, even with a button focused (here: "Hand over control")
    ActionChains(browser).send_keys("q1[").perform()
    browser.execute_script("document.getElementById('handover').focus()")
    ActionChains(browser).key_down(Keys.SPACE).key_up(Keys.SPACE).perform()
    time.sleep(0.3)
    assert _status(port)["state"] == "idle"
    assert browser.find_element("id", "control").text == "you hold control"

    # a jog key without the deadman moves nothing
    ActionChains(browser).key_down("w").perform()
    time.sleep(0.5)
    assert _status(port)["state"] == "idle"
    # Space held with W: the arm follows +x for as long as both are held
    ActionChains(browser).key_down(Keys.SPACE).perform()
    following = _wait(port, lambda s: s["state"] == "following")
    assert following["deadman"] and following["jog"] == ["KeyW"]
    samples = []
    for _ in range(40):  # 2 s
        time.sleep(0.05)
        samples.append(_status(port))
    held = samples[-1]
    moved = 1e3 * np.array(held["ee_position"]) - start
    elapsed = held["t"] - following["t"]
    assert elapsed > 1.0
    assert abs(moved[1]) < 0.5 and abs(moved[2]) < 0.5, moved  # nothing across
    stalls = sum(not s["deadman"] for s in samples)
    if stalls == 0:
        # 1 cm/s along +x for the simulated time it was held (less the 1 mm the 0.05 m/s²
        # acceleration limit costs at the start)
        assert abs(moved[0] - (10.0 * elapsed - 1.0)) < 1.5, (moved, elapsed)
    else:
        # a page stalled past 0.25 s on this loaded machine (its input_gap_ms says so): the
        # arm halted then and went on after (the deadman is never latched); it still went
        # along +x, never faster than commanded
        print(f"{stalls} of 40 samples released: page stalls up to "
              f"{max(s['input_gap_ms'] or 0 for s in samples)} ms")  # fmt: skip
        assert 3.0 < moved[0] < 10.0 * elapsed + 0.5, (moved, elapsed)
        assert stalls < 30
    assert held["axis_distance_mm"] < 0.02
    ActionChains(browser).key_up(Keys.SPACE).perform()
    # released → at rest within 0.25 s of simulated time (the release seen on the first
    # step without the deadman; the status is polled every 20 ms of wall time)
    off = _wait(port, lambda s: not s["deadman"], timeout=2.0)
    still = _wait(port, lambda s: s["state"] == "idle" and s["speed"] == 0.0, timeout=2.0)
    assert still["state"] == "idle" and still["speed"] == 0.0
    assert still["t"] - off["t"] <= 0.25 + 0.025, (off["t"], still["t"])
    ActionChains(browser).key_up("w").perform()
    after = 1e3 * np.array(_status(port)["ee_position"])
    time.sleep(0.5)
    assert np.max(np.abs(1e3 * np.array(_status(port)["ee_position"]) - after)) < 0.2

    # the on-screen button held by the pointer is the deadman too
    button = browser.find_element("id", "enable")
    ActionChains(browser).key_down("a").click_and_hold(button).perform()
    assert _wait(port, lambda s: s["state"] == "following")["jog"] == ["KeyA"]
    time.sleep(0.6)
    browser.save_screenshot(str(tmp_path / "console.png"))
    ActionChains(browser).release(button).key_up("a").perform()
    assert _wait(port, lambda s: s["state"] == "idle", timeout=2.0)["state"] == "idle"

    # a hidden tab halts (the page says so on visibilitychange)
    ActionChains(browser).key_down("r").key_down(Keys.SPACE).perform()
    assert _wait(port, lambda s: s["state"] == "following")["state"] == "following"
    browser.execute_script(
        "Object.defineProperty(document, 'visibilityState', {value: 'hidden', configurable: true});"
        "document.dispatchEvent(new Event('visibilitychange'));"
    )
    assert _wait(port, lambda s: s["state"] == "idle", timeout=2.0)["state"] == "idle"
    ActionChains(browser).key_up(Keys.SPACE).key_up("r").perform()

    from matplotlib.image import imread

    pixels = imread(tmp_path / "console.png")
    assert pixels.shape[0] > 500 and float(np.std(pixels[..., :3])) > 0.05
    shutil.copy(tmp_path / "console.png", "/tmp/cjik-console-test.png")  # (to look at)


def test_the_emergency_stop_latches_on_the_page_and_a_lost_page_halts(console, browser):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    port, _ = console
    browser.get(f"http://127.0.0.1:{port}/?token={TOKEN}")
    time.sleep(1.5)
    browser.find_element("id", "estop").click()
    ActionChains(browser).key_down("d").key_down(Keys.SPACE).perform()
    time.sleep(0.5)
    s = _status(port)
    assert s["estop"] and not s["deadman"] and s["state"] == "idle"
    assert browser.find_element("id", "estop-banner").is_displayed()
    ActionChains(browser).key_up(Keys.SPACE).key_up("d").perform()
    browser.find_element("id", "reset").click()
    assert not _wait(port, lambda s: not s["estop"])["estop"]
    # holding again, then the page goes away: the connection's loss halts the arm
    ActionChains(browser).key_down("d").key_down(Keys.SPACE).perform()
    assert _wait(port, lambda s: s["state"] == "following")["state"] == "following"
    browser.get("about:blank")
    assert _wait(port, lambda s: s["state"] == "idle", timeout=2.0)["state"] == "idle"
    ActionChains(browser).key_up(Keys.SPACE).key_up("d").perform()


def test_bad_flags_are_one_line_and_only_loopback_goes_without_a_warning():
    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "console", "--token", "short"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 1 and done.stderr.count("\n") == 1 and "--token" in done.stderr
    done = subprocess.run(
        [sys.executable, "-m", "cjik.cli", "console", "no_such_task"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 1 and done.stderr.startswith("cjik: error:")
    # (no test binds anything but loopback: the host check itself)
    from cjik.cli.console import _loopback

    assert _loopback("127.0.0.1") and _loopback("localhost") and _loopback("::1")
    assert not _loopback("0.0.0.0") and not _loopback("10.1.2.3") and not _loopback("robot.lan")


def test_the_console_operates_the_bridge_over_dds(tmp_path):
    """``cjik console --domain N`` with ``cjik sim-robot`` and ``cjik bridge`` on loopback DDS:
    the page's held deadman and W move the simulated arm along +x through the bridge, a
    release halts it, and the bridge's status comes back to the page."""
    pytest.importorskip("cyclonedds")
    from websockets.asyncio.client import connect

    domain, port = 23, _free_port()
    run = [sys.executable, "-m", "cjik.cli"]
    procs = [
        subprocess.Popen(run + ["sim-robot", "paper_sine_x", "--domain", str(domain),
                                "--duration", "45", "--metrics", str(tmp_path / "sim.json")],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen(run + ["bridge", "paper_sine_x", "--domain", str(domain), "--duration",
                                "45"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen(run + ["console", "paper_sine_x", "--domain", str(domain), "--port",
                                str(port), "--token", TOKEN, "--duration", "40"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
    ]  # fmt: skip
    try:
        assert procs[2].stdout.readline().startswith("console: http://127.0.0.1:")
        # the bridge engaged (idle: it has the robot's joint states), the page has them too
        heard = _wait(port, lambda s: s["state"] == "idle" and "ee_position" in s, 30.0)
        assert heard["state"] == "idle" and "ee_position" in heard, heard

        async def hold(seconds: float) -> None:
            async with connect(f"ws://127.0.0.1:{port}/ws?token={TOKEN}") as ws:
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    await ws.send(json.dumps({"type": "input", "keys": ["KeyW"], "deadman": True,
                                              "linear": 0.01}))  # fmt: skip
                    await asyncio.sleep(0.05)
                await ws.send(json.dumps({"type": "input", "keys": [], "deadman": False}))
                await asyncio.sleep(1.0)

        start = 1e3 * np.array(heard["ee_position"])
        asyncio.run(hold(3.0))
        after = _status(port)
        moved = 1e3 * np.array(after["ee_position"]) - start
        # 1 cm/s for 3 s (measured 28.8 mm: the 0.2 s acceleration ramp, the halt), nothing across
        assert 26.0 < moved[0] < 31.0 and np.all(np.abs(moved[1:]) < 0.1), moved
        assert after["state"] == "idle" and after["axis_distance_mm"] < 0.02
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            p.wait(timeout=30)
    metrics = json.loads((tmp_path / "sim.json").read_text())
    assert metrics["max_axis_distance"] < 5e-5 and metrics["contact_steps"] == 0, metrics


# -- a contact: its status from both backends, the page's line, and Reset ---------------------
POKE = 3.0  # [N] on the inserted link, from the rim's side (along −u in the plate)


@pytest.fixture(scope="module")
def contact_task(tmp_path_factory):
    """paper_sine_x with contact sensing (thresholds calibrated on 1.5 s of its noise-free
    run: the 0.05 N·m floor on every joint) and a 3 N push on the inserted link from 0.3 to
    0.6 s: the detector fires, the reaction backs the link off and holds. A function:
    each call a task with its own push."""
    import dataclasses

    import mujoco

    import cjik
    from cjik.experiments.build import build_loop, calibrate_task
    from cjik.experiments.sensing import with_sensing
    from cjik.sensing.contact import save_thresholds
    from cjik.sim.disturbances import Disturbance
    from cjik.sim.faults import Faults

    task = cjik.load_task("paper_sine_x")
    thresholds, about = calibrate_task(task, duration=1.5)
    path = save_thresholds(tmp_path_factory.mktemp("contact") / "th.json", thresholds, **about)
    base = build_loop(task, duration=0.1)
    body, force = base.constraint.body, -POKE * base.scene.plate_axes[:, 0]

    class Push(Disturbance):
        """The force at the link's origin between 0.3 and 0.6 s (MuJoCo's xfrc_applied)."""

        def stepped(self, data: mujoco.MjData) -> None:
            on = 0.3 <= data.time < 0.6
            data.xfrc_applied[data.model.body(body).id] = [*(force if on else 0.0 * force), 0, 0, 0]

    def make():
        return dataclasses.replace(with_sensing(task, thresholds=str(path)),
                                   faults=Faults(extra=(Push(),)))  # fmt: skip

    return make


def _poll(read, predicate, timeout: float):
    """read() every 5 ms until predicate(value) (bounded by ``timeout`` [s]); the last value."""
    end = time.monotonic() + timeout
    value = read()
    while not predicate(value) and time.monotonic() < end:
        time.sleep(0.005)
        value = read()
    return value


def test_the_sim_shows_a_contact_and_reset_resumes_from_its_hold(contact_task):
    """SimBackend at real time, nobody at the page: the push is felt; the status says state
    ``contact`` with the force the Teleop estimated at that step (3 N while felt), then
    ``holding`` (the detector released, the opening moved); the hold lasts until
    request("reset"), after which Teleop is idle again, the opening left where it was
    moved, and the status has no contact."""
    from cjik.console.backends import SimBackend
    from cjik.teleop import State

    backend = SimBackend(contact_task(), duration=8.0)
    steps: dict = {}
    backend.loop.observer = lambda t, step: steps.__setitem__(round(t, 4), step)
    centre = np.array(backend.loop.scene.opening_centre)
    seen: list = []

    def read() -> dict:
        status = backend.snapshot()["status"]
        seen.append(status)
        return status

    backend.start()
    try:
        held = _poll(read, lambda s: s["t"] >= 1.5, timeout=10.0)
        assert backend.loop.teleop.state is State.CONTACT  # 0.9 s of holding: no reset yet
        backend.request("reset")
        after = _poll(read, lambda s: s["t"] >= held["t"] + 0.5, timeout=5.0)
        resumed = backend.loop.teleop.state
    finally:
        backend.stop()
    json.dumps(seen, allow_nan=False)  # strict JSON all along
    assert all(s["contact"] is None and s["state"] == "idle" for s in seen if s["t"] < 0.3)
    felt = [s for s in seen if s["contact"] is not None and s["contact"]["detected"]]
    assert felt and all(s["state"] == "contact" for s in felt)
    for s in felt + [held]:  # the force and direction the Teleop estimated at that step
        own = steps[s["t"]].contact
        assert s["contact"]["force_n"] == pytest.approx(own.magnitude, abs=1e-4)
        assert s["contact"]["direction_deg"] == pytest.approx(np.degrees(own.direction), abs=0.01)
    assert max(s["contact"]["force_n"] for s in felt) == pytest.approx(POKE, rel=0.05)  # 3.04 N
    assert held["state"] == "contact" and held["contact"]["reaction"] == "holding"
    assert not held["contact"]["detected"] and held["speed"] == 0.0
    # backed off 2 mm and until the detector released (3.75 mm: the push lasts 0.3 s)
    assert held["contact"]["opening_moved_mm"] > 1.95
    assert resumed is State.IDLE and after["state"] == "idle" and after["contact"] is None
    moved = 1e3 * np.linalg.norm(np.array(backend.loop.constraint.opening) - centre)
    assert moved == pytest.approx(held["contact"]["opening_moved_mm"], abs=1e-3)  # kept


def test_the_bridge_console_shows_the_bridges_contact_and_reset_publishes_it_once():
    """BridgeBackend on a loopback DDS domain, a test participant in the bridge's place: a
    /cjik/status in the bridge's format (its own _contact_values) with no contact → the
    page's Reset clears the e-stop and publishes nothing; with a contact hold → the status
    carries the contact and state ``contact``, and one Reset publishes exactly one
    Bool(True) on /cjik/reset."""
    pytest.importorskip("cyclonedds")
    import random

    from conftest import until

    import cjik
    from cjik.console.bridge import BridgeBackend
    from cjik.ros import DEFAULT_QOS, Participant, cdr
    from cjik.ros import messages as m
    from cjik.ros.bridge import _contact_values
    from cjik.teleop import State
    from cjik.teleop.controller import Contact, TeleopStep

    domain = random.choice([d for d in range(1, 201) if d != 23])  # (23: the CLI test's)
    backend = BridgeBackend(cjik.load_task("paper_sine_x"), domain=domain, duration=30.0)
    # (Cyclone keeps one configuration per domain and process: the backend's loopback one)
    dds = Participant(domain)
    try:
        status = dds.publisher("/cjik/status", m.DiagnosticArray)
        resets = dds.subscriber("/cjik/reset", m.Bool, m.with_depth(DEFAULT_QOS, 100))
        backend.start()
        until(lambda: status.matched() >= 1 and resets.matched() >= 1)

        def say(level: int, state: str, step: TeleopStep | None) -> dict:
            values = {"state": state, **_contact_values("on: 7 arm joints", step)}
            status.write_cdr(cdr.encode_diagnostic_array(time.time(), level, "cjik", state,
                                                         "gen3", list(values.items())))  # fmt: skip
            return _poll(lambda: backend.snapshot()["status"], lambda s: s["state"] == state, 5.0)

        backend.input.emergency_stop()
        idle = say(m.DiagnosticStatus.OK, "idle", None)
        assert idle["state"] == "idle" and idle["contact"] is None and idle["estop"]
        backend.request("reset")
        time.sleep(0.3)  # (12 operator cycles)
        assert not backend.snapshot()["status"]["estop"] and resets.take() == []

        contact = Contact(np.zeros(3), 2.345, np.radians(-150.0), False, "holding", 2.0e-3)
        step = TeleopStep(np.zeros(7), np.zeros(7), State.CONTACT, None, 0.0, "", contact=contact)
        shown = say(m.DiagnosticStatus.WARN, "contact", step)
        json.dumps(shown, allow_nan=False)
        assert shown["state"] == "contact"
        assert shown["contact"] == {"detected": False, "force_n": 2.345, "direction_deg": -150.0,
                                    "reaction": "holding", "opening_moved_mm": 2.0}  # fmt: skip
        backend.request("reset")
        got: list = []
        until(lambda: bool(got.extend(resets.take()) or got))
        time.sleep(0.3)
        got.extend(resets.take())
        assert [g.data for g in got] == [True] and backend.operator.resets == 1
    finally:
        dds.close()
        backend.stop()


@contextlib.contextmanager
def _serving(backend):
    """A ConsoleServer for ``backend`` on a free loopback port in a thread, the backend
    running; yields the port; stops both (bounded)."""
    from cjik.console.server import ConsoleServer

    server = ConsoleServer(backend, TOKEN, host="127.0.0.1", port=0)
    ready, box = threading.Event(), {}

    async def main() -> None:
        box["loop"], box["until"] = asyncio.get_running_loop(), asyncio.Event()
        started = asyncio.Event()
        task = asyncio.create_task(server.serve(box["until"], started))
        await started.wait()
        ready.set()
        await task

    thread = threading.Thread(target=asyncio.run, args=(main(),), daemon=True)
    thread.start()
    try:
        assert ready.wait(10.0)
        backend.start()
        yield server.port
    finally:
        if "loop" in box:
            box["loop"].call_soon_threadsafe(box["until"].set)
        thread.join(10.0)
        backend.stop()


def test_the_page_shows_the_contact_and_its_reset_resumes(contact_task, browser, tmp_path):
    """The page in Chromium during the contact hold: the state reads CONTACT and the line
    says the force, the hold and "press Reset"; a click on Reset resumes (Teleop idle) and
    the line goes."""
    from cjik.console.backends import SimBackend
    from cjik.teleop import State

    def page() -> dict:  # (one round trip: a software-rendered page answers slowly)
        return browser.execute_script(
            "const b = document.getElementById('contact-banner');"
            "return {line: b.hidden ? '' : b.textContent,"
            " state: document.getElementById('state').textContent,"
            " control: document.getElementById('control').textContent};"
        )

    backend = SimBackend(contact_task(), duration=30.0)
    with _serving(backend) as port:
        browser.get(f"http://127.0.0.1:{port}/?token={TOKEN}")
        held = _wait(port, lambda s: (s["contact"] or {}).get("reaction") == "holding", 10.0)
        assert held["state"] == "contact", held
        # (a frame may come before the page hears it holds control: both awaited)
        shown = _poll(page, lambda p: "press Reset" in p["line"]
                      and p["control"] == "you hold control", timeout=10.0)  # fmt: skip
        line = re.fullmatch(r"contact (\d+\.\d\d) N at (-?\d+)° in the plate \(released\), "
                            r"holding — press Reset to resume", shown["line"])  # fmt: skip
        assert line, shown
        c = held["contact"]  # (the page rounds: 2 decimals, whole degrees)
        assert float(line[1]) == pytest.approx(c["force_n"], abs=0.0051)
        assert float(line[2]) == pytest.approx(c["direction_deg"], abs=0.51)
        assert shown["state"] == "CONTACT" and shown["control"] == "you hold control"
        time.sleep(0.5)  # (the view drawn)
        browser.save_screenshot(str(tmp_path / "contact.png"))
        browser.find_element("id", "reset").click()
        after = _wait(port, lambda s: s["state"] == "idle" and s["contact"] is None, 5.0)
        assert after["state"] == "idle" and backend.loop.teleop.state is State.IDLE
        shown = _poll(page, lambda p: p["state"] == "IDLE", timeout=5.0)
        assert shown["line"] == "" and shown["state"] == "IDLE", shown
        browser.get("about:blank")
    from matplotlib.image import imread

    pixels = imread(tmp_path / "contact.png")
    assert pixels.shape[0] > 500 and float(np.std(pixels[..., :3])) > 0.05
