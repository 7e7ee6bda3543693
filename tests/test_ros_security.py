"""DDS Security on loopback: a participant without a valid certificate cannot move the arm.

In a temporary SROS2-style keystore the test makes, with the ``openssl`` command, a CA
(ECDSA P-256, both identity CA and permissions CA, as SROS2's default keystore), the
governance (unauthenticated participants not allowed, discovery, liveliness, messages and
data encrypted) and three enclaves, each a certificate, a key and permissions (signed):
``/cjik/bridge``, ``/cjik/robot`` and ``/cjik/operator``. Then, all on loopback (127.0.0.1,
multicast off) on a random domain:

- ``cjik bridge --enclave .../cjik/bridge``;
- a robot (``--enclave .../cjik/robot``): it publishes joint states at 100 Hz and executes
  the bridge's JointTrajectory velocities (a perfect velocity tracker), logging every
  command — the authorised listener;
- (b) a participant without security and (c) one whose certificate another CA signed for
  the operator's very subject (with the operator's public CA certificate, governance and
  permissions), both publishing twists and the deadman at 40 Hz for 1.5 s;
- (a) then the authorised operator, the same stream for 1 s.

During (b) and (c) every command the robot receives has zero velocities and the robot does
not move; during (a) it moves. Neither intruder ever matches the bridge or hears its status.

Needs cyclonedds-python built against a Cyclone DDS with the security plugins (the PyPI
wheel has none): ``tools/build-secure-cyclonedds DIR`` builds 0.10.5 against Debian's
libddsc0debian into DIR, and ``CJIK_DDS_SECURITY_PATH=DIR`` points this test at it (every
DDS process here runs with ``PYTHONPATH=DIR``; the test process itself makes no participant).
Skipped, with the reason, when that is not set or the plugins are missing.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import Procs, require_system

pytest.importorskip("cyclonedds")

TASK = "paper_sine_x"
PROCESS_BOUND = 40.0  # [s] no process lives longer
INTRUDER_TIME = 1.5  # [s] the intruders stream this long
OPERATOR_TIME = 1.0  # [s] the authorised operator streams this long
SPEED = 0.01  # [m/s] along world x
ROOT = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------------------------------------
# the keystore


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def _ca(folder: Path, name: str) -> tuple[Path, Path]:
    """A self-signed ECDSA P-256 CA: (certificate, key)."""
    folder.mkdir(parents=True, exist_ok=True)
    key, cert = folder / f"{name}.key.pem", folder / f"{name}.cert.pem"
    _openssl("ecparam", "-name", "prime256v1", "-genkey", "-noout", "-out", str(key), cwd=folder)
    _openssl("req", "-x509", "-new", "-key", str(key), "-sha256", "-days", "2",
             "-subj", "/C=NL/O=cjik test/CN=cjik test CA", "-out", str(cert), cwd=folder)  # fmt: skip
    return cert, key


def _identity(folder: Path, ca: tuple[Path, Path], subject: str) -> None:
    """``cert.pem`` and ``key.pem`` in ``folder``: a P-256 key, a certificate by ``ca``."""
    folder.mkdir(parents=True, exist_ok=True)
    key, csr, cert = folder / "key.pem", folder / "req.csr", folder / "cert.pem"
    _openssl("ecparam", "-name", "prime256v1", "-genkey", "-noout", "-out", str(key), cwd=folder)
    _openssl("req", "-new", "-key", str(key), "-subj", subject, "-out", str(csr), cwd=folder)
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey", str(ca[1]),
             "-set_serial", str(random.getrandbits(62)), "-sha256", "-days", "2",
             "-out", str(cert), cwd=folder)  # fmt: skip
    csr.unlink()


def _sign(ca: tuple[Path, Path], document: Path, signed: Path) -> None:
    """S/MIME-sign an XML document with the permissions CA (clear text, as SROS2 does)."""
    _openssl("smime", "-sign", "-text", "-in", str(document), "-out", str(signed),
             "-signer", str(ca[0]), "-inkey", str(ca[1]), cwd=document.parent)  # fmt: skip


GOVERNANCE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains><id_range><min>0</min><max>230</max></id_range></domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>ENCRYPT</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"""

PERMISSIONS = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{name}">
      <subject_name>{subject}</subject_name>
      <validity><not_before>2020-01-01T00:00:00</not_before><not_after>2100-01-01T00:00:00</not_after></validity>
      <allow_rule>
        <domains><id_range><min>0</min><max>230</max></id_range></domains>
        <publish><topics>{publish}</topics></publish>
        <subscribe><topics>{subscribe}</topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"""

COMMAND = "rt/joint_trajectory_controller/joint_trajectory"
#: enclave → (topics it publishes, topics it subscribes to), DDS names
GRANTS = {
    "bridge": (
        [COMMAND, "rt/cjik/status"],
        [
            "rt/joint_states",
            "rt/cjik/twist",
            "rt/spacenav/twist",
            "rt/cjik/enable",
            "rt/cjik/reset",
        ],
    ),
    "robot": (["rt/joint_states"], [COMMAND, "rt/cjik/status"]),
    "operator": (["rt/cjik/twist", "rt/cjik/enable", "rt/cjik/reset"], ["rt/cjik/status"]),
}


def _subject(name: str) -> str:
    """The certificate subject of an enclave, as OpenSSL's ``-subj``; Cyclone DDS 0.10
    compares permission subjects split at commas without trimming, so the permissions
    spell it with no spaces (``_permission_subject``)."""
    return f"/C=NL/O=cjik/CN={name}"


def _permission_subject(name: str) -> str:
    return f"CN={name},O=cjik,C=NL"


def make_keystore(root: Path) -> dict[str, Path]:
    """An SROS2-style keystore under ``root``: ``keystore/enclaves/cjik/{bridge,robot,
    operator}`` and, for the intruder, ``rogue/enclaves/cjik/operator`` (another CA's
    certificate for the operator's subject, the real enclave's public files). Returns the
    enclave directories by name."""
    keystore = root / "keystore"
    ca = _ca(keystore / "private", "ca")
    public = keystore / "public"
    public.mkdir(parents=True)
    for name in ("ca", "identity_ca", "permissions_ca"):
        shutil.copy(ca[0], public / f"{name}.cert.pem")
    enclaves = keystore / "enclaves"
    enclaves.mkdir()
    (enclaves / "governance.xml").write_text(GOVERNANCE)
    _sign(ca, enclaves / "governance.xml", enclaves / "governance.p7s")
    out = {}
    for name, (publish, subscribe) in GRANTS.items():
        folder = enclaves / "cjik" / name
        _identity(folder, ca, _subject(f"cjik_{name}"))
        (folder / "permissions.xml").write_text(
            PERMISSIONS.format(
                name=f"cjik_{name}",
                subject=_permission_subject(f"cjik_{name}"),
                publish="".join(f"<topic>{t}</topic>" for t in publish),
                subscribe="".join(f"<topic>{t}</topic>" for t in subscribe),
            )
        )
        _sign(ca, folder / "permissions.xml", folder / "permissions.p7s")
        shutil.copy(enclaves / "governance.p7s", folder / "governance.p7s")
        shutil.copy(ca[0], folder / "identity_ca.cert.pem")
        shutil.copy(ca[0], folder / "permissions_ca.cert.pem")
        out[name] = folder
    # the intruder: everything public copied from the operator's enclave, and a certificate
    # for the operator's subject from a CA of its own (which it trusts as its identity CA)
    rogue_ca = _ca(root / "rogue" / "private", "ca")
    rogue = root / "rogue" / "enclaves" / "cjik" / "operator"
    _identity(rogue, rogue_ca, _subject("cjik_operator"))
    for f in ("governance.p7s", "permissions.p7s", "permissions_ca.cert.pem"):
        shutil.copy(out["operator"] / f, rogue / f)
    shutil.copy(rogue_ca[0], rogue / "identity_ca.cert.pem")
    out["rogue"] = rogue
    return out


# ---------------------------------------------------------------------------------------------
# the processes (cjik.ros on the secure cyclonedds)

ROBOT = textwrap.dedent(
    r"""
    import json, signal, sys, time
    import numpy as np
    from cjik.ros import SENSOR_QOS, Participant, loopback_config, to_time
    from cjik.ros import messages as m
    from cjik.ros.transport import Security

    domain, enclave, seconds, out = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), sys.argv[4]
    names, q = json.loads(sys.argv[5]), np.array(json.loads(sys.argv[6]))
    config = loopback_config(security=Security.from_enclave(enclave))
    log = {"commands": [], "status": [], "q": []}
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    with Participant(domain, config) as dds:
        states = dds.publisher("/joint_states", m.JointState, SENSOR_QOS)
        commands = dds.subscriber("/joint_trajectory_controller/joint_trajectory", m.JointTrajectory)
        status = dds.subscriber("/cjik/status", m.DiagnosticArray)
        print("up", flush=True)
        start = time.monotonic()
        qdot, fresh = np.zeros(len(q)), -1.0
        k = 0
        while True:
            wake = start + k * 0.01
            if wake - start > seconds or stop:
                break
            time.sleep(max(0.0, wake - time.monotonic()))
            now = time.time()
            for msg in commands.take():
                index = {n: i for i, n in enumerate(msg.joint_names)}
                v = np.array([msg.points[0].velocities[index[n]] for n in names])
                log["commands"].append([now, float(np.max(np.abs(v)))])
                qdot, fresh = v, time.monotonic()
                if len(log["commands"]) == 1:
                    print("commanded", flush=True)
            for msg in status.take():
                values = {v.key: v.value for s in msg.status for v in s.values}
                log["status"].append([now, values.get("state", "")])
            if time.monotonic() - fresh > 0.1:  # the robot's own watchdog
                qdot = np.zeros(len(q))
            q = q + qdot * 0.01
            states.write(m.JointState(header=m.Header(stamp=to_time(now)), name=names,
                                      position=[float(x) for x in q]))
            log["q"].append([now, *[float(x) for x in q]])
            k += 1
    with open(out, "w") as f:
        json.dump(log, f)
    print("done", flush=True)
    """
)

OPERATOR = textwrap.dedent(
    r"""
    import sys, time
    from cjik.ros import Participant, loopback_config, to_time
    from cjik.ros import messages as m
    from cjik.ros.transport import Security

    domain, enclave, seconds, speed = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
    wait_for_bridge = sys.argv[5] == "wait"
    security = Security.from_enclave(enclave) if enclave != "-" else None
    with Participant(domain, loopback_config(security=security)) as dds:
        twist = dds.publisher("/cjik/twist", m.TwistStamped)
        enable = dds.publisher("/cjik/enable", m.Bool)
        status = dds.subscriber("/cjik/status", m.DiagnosticArray)
        heard = 0
        end = time.monotonic() + 15.0
        while wait_for_bridge and time.monotonic() < end:  # the bridge hears us and runs
            heard += len(status.take())
            if heard and twist.matched() and enable.matched():
                break
            time.sleep(0.01)
        else:
            time.sleep(1.0)  # an intruder: time for discovery (which never completes)
        start = time.monotonic()
        print(f"go {time.time():.6f}", flush=True)
        k, matched = 0, 0
        while start + k / 40.0 - start <= seconds:
            time.sleep(max(0.0, start + k / 40.0 - time.monotonic()))
            vel = m.Twist(linear=m.Vector3(speed, 0.0, 0.0))
            twist.write(m.TwistStamped(header=m.Header(to_time(time.time()), "world"), twist=vel))
            enable.write(m.Bool(True))
            heard += len(status.take())
            matched = max(matched, twist.matched(), enable.matched())
            k += 1
        print(f"last {time.time():.6f} {k} matched {matched} heard {heard}", flush=True)
    """
)


def _secure_path() -> Path:
    """The directory of the secure cyclonedds, or skip (with the reason)."""
    value = os.environ.get("CJIK_DDS_SECURITY_PATH", "").strip()
    require_system(
        bool(value),
        "CJIK_DDS_SECURITY_PATH is not set: it names a directory with cyclonedds-python "
        "built against a Cyclone DDS that has the security plugins "
        "(tools/build-secure-cyclonedds DIR builds it on Debian)",
    )
    require_system(
        shutil.which("openssl") is not None,
        "the openssl command is not installed (it makes the test's CA)",
    )
    path = Path(value).resolve()
    assert (path / "cyclonedds").is_dir(), f"CJIK_DDS_SECURITY_PATH={path} holds no cyclonedds"
    return path


def _env(secure: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    for key in ("ROS_DOMAIN_ID", "CYCLONEDDS_URI", "CYCLONEDDS_HOME", "PYTHONPATH"):
        env.pop(key, None)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONFAULTHANDLER"] = "1"  # a crash shows where, in the process's .err
    if secure is not None:  # the secure binding shadows the environment's cyclonedds
        env["PYTHONPATH"] = os.pathsep.join([str(secure), str(ROOT)])
    return env


PROBE = """
import cyclonedds.core, importlib.metadata as md
from cjik.ros.transport import _loaded_libddsc, find_security_plugins
print(md.version("cyclonedds"), _loaded_libddsc(), find_security_plugins())
"""


def test_only_an_authorised_operator_moves_the_arm(tmp_path):
    secure = _secure_path()
    probe = subprocess.run(
        [sys.executable, "-c", PROBE],
        env=_env(secure),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert probe.returncode == 0, probe.stderr
    version, libddsc, plugins = probe.stdout.split()
    print(f"cyclonedds {version} on {libddsc}, security plugins in {plugins}")
    require_system(
        plugins != "None", f"no DDS Security plugins beside {libddsc} (Debian: libddsc0debian)"
    )

    t0 = time.monotonic()
    enclaves = make_keystore(tmp_path)
    print(f"keystore made in {time.monotonic() - t0:.2f} s")
    from cjik.experiments.build import build_loop
    from cjik.experiments.taskfile import load_task

    loop = build_loop(load_task(TASK), mode="kinematic", duration=1.0)
    robot, q0 = loop.robot, loop.q0
    domain = str(random.randint(1, 230))  # the security documents allow 0..230
    procs = Procs(tmp_path, _env(secure), PROCESS_BOUND)
    try:
        bridge_time = 25.0
        # the robot below publishes robot.joint_names: the flipper as flipper_height
        procs.start("bridge", ["-m", "cjik.cli", "bridge", TASK, "--domain", domain,
                               "--enclave", str(enclaves["bridge"]), "--flipper-height",
                               "--duration", str(bridge_time)])  # fmt: skip
        names, q = json.dumps(list(robot.joint_names)), json.dumps([float(x) for x in q0])
        procs.start("robot", ["-c", ROBOT, domain, str(enclaves["robot"]), str(bridge_time),
                              "robot.json", names, q])  # fmt: skip
        procs.line("robot", "commanded", 30)  # the secure bridge drives the secure robot
        up = time.monotonic()

        # (b) no security at all and (c) another CA's certificate for the operator's subject
        procs.start("plain", ["-c", OPERATOR, domain, "-", str(INTRUDER_TIME), str(SPEED),
                              "nowait"])  # fmt: skip
        procs.start("rogue", ["-c", OPERATOR, domain, str(enclaves["rogue"]),
                              str(INTRUDER_TIME), str(SPEED), "nowait"])  # fmt: skip
        for name in ("plain", "rogue"):
            assert procs.wait(name, 20) == 0, procs.err(name)
        intruders = {n: (procs.line(n, "go ", 1).split(), procs.line(n, "last ", 1).split())
                     for n in ("plain", "rogue")}  # fmt: skip
        # (a) the authorised operator
        procs.start("operator", ["-c", OPERATOR, domain, str(enclaves["operator"]),
                                 str(OPERATOR_TIME), str(SPEED), "wait"])  # fmt: skip
        assert procs.wait("operator", 25) == 0, procs.err("operator")
        go = float(procs.line("operator", "go ", 1).split()[1])
        operator = procs.line("operator", "last ", 1).split()
        time.sleep(0.6)  # the halt reaches the robot
        procs.procs["bridge"].terminate()  # SIGTERM: the bridge halts and prints its summary
        assert procs.wait("bridge", 10) == 0, procs.err("bridge")
        procs.procs["robot"].terminate()  # it writes its log and ends
        assert procs.wait("robot", 10) == 0, procs.err("robot")
        summary = procs.line("bridge", "bridge:", 1)
        rejected = procs.err("bridge").count("handshake reply failed")
    finally:
        procs.close()
    log = json.loads((tmp_path / "robot.json").read_text())
    commands = np.array(log["commands"])  # (time, max |joint speed|) of every command
    qs = np.array(log["q"])  # (time, q...) of every state published
    print(summary)
    print(f"wall {time.monotonic() - t0:.1f} s ({time.monotonic() - up:.1f} s after the "
          f"robot was first commanded)")  # fmt: skip

    # (b), (c): the intruders streamed, matched nothing, heard nothing, moved nothing
    start = min(float(go_[1]) for go_, _ in intruders.values())
    end = max(float(last[1]) for _, last in intruders.values()) + 0.3
    window = (commands[:, 0] >= start) & (commands[:, 0] <= end)
    for name, (_, last) in intruders.items():
        sent, matched, heard = int(last[2]), int(last[4]), int(last[6])
        print(f"{name}: {sent} twists and enables in {INTRUDER_TIME} s, matched {matched} "
              f"subscribers, heard {heard} status messages")  # fmt: skip
        assert sent > 50 and matched == 0 and heard == 0
    before = commands[:, 0] < go
    print(f"while they streamed: {int(window.sum())} commands, largest joint speed "
          f"{commands[window, 1].max():g} rad/s; before the operator: {int(before.sum())} "
          f"commands, largest speed {commands[before, 1].max():g}; bridge states "
          f"{sorted({s for t, s in log['status'] if t < go})}; handshakes the bridge refused: "
          f"{rejected}")  # fmt: skip
    assert window.sum() > 40  # the bridge was commanding the robot all along
    assert np.all(commands[before, 1] == 0.0)  # and never with a speed
    still = qs[qs[:, 0] < go, 1:]
    assert np.all(still == still[0])  # the robot did not move
    assert {s for t, s in log["status"] if t < go} <= {"stale", "idle"}  # never following
    assert rejected > 0  # the impostor's certificate was refused

    # (a): the authorised operator moves the arm
    sent, matched = int(operator[2]), int(operator[4])
    twists = int(summary.split("(")[-1].split()[0])  # "... (N twists)": what the bridge took
    moving = (commands[:, 0] >= go) & (commands[:, 1] > 0)
    robot_q = qs[-1, 1:]
    moved = robot.ee_pose(robot_q).translation - robot.ee_pose(still[0]).translation
    print(f"operator: {sent} twists, the bridge took {twists}; {int(moving.sum())} commands "
          f"with speed; the end effector moved {1e3 * moved} mm")  # fmt: skip
    assert matched >= 1 and 0 < twists <= sent
    assert moving.sum() > 20
    assert 0.5 * SPEED * OPERATOR_TIME < moved[0] < 1.5 * SPEED * OPERATOR_TIME


# ---------------------------------------------------------------------------------------------
# the configuration (no DDS Security needed: the XML is only written, never given to Cyclone)

from cjik.exceptions import InvalidInputError  # noqa: E402
from cjik.ros import transport  # noqa: E402
from cjik.ros.bridge import BridgeConfig  # noqa: E402
from cjik.ros.transport import ENCLAVE_FILES, Security, loopback_config, with_security  # noqa: E402


def _enclave(folder: Path) -> Path:
    """A directory with an SROS2 enclave's file names (placeholder contents)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in ENCLAVE_FILES.values():
        (folder / name).write_text(name)
    return folder


def _plugins(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name in transport.SECURITY_PLUGINS:
        (folder / f"libdds_security_{name}.so").write_text("")
    return folder


def test_an_enclave_gives_the_security_element(tmp_path):
    enclave = _enclave(tmp_path / "keystore" / "enclaves" / "cjik" / "bridge")
    security = Security.from_enclave(enclave, plugins=_plugins(tmp_path / "lib"))
    assert security.identity_certificate == enclave / "cert.pem"
    assert security.permissions == enclave / "permissions.p7s"
    config = loopback_config(security=security)
    assert config.index("<Security>") > config.index("</Discovery>")  # under <Domain>
    assert config.endswith("</Security></Domain></CycloneDDS>")
    for field, name in ENCLAVE_FILES.items():
        assert f"file:{enclave / name}<" in config, field
    for name in ("auth", "ac", "crypto"):
        assert f'path="{tmp_path / "lib"}/libdds_security_{name}.so"' in config
    assert 'initFunction="init_authentication"' in config
    # a configuration of the user's own gets the element as one more fragment
    merged = with_security("<CycloneDDS><Domain><General/></Domain></CycloneDDS>\n", security)
    assert merged.startswith("<CycloneDDS><Domain><General/></Domain></CycloneDDS>,<CycloneDDS>")
    assert merged.endswith(security.xml() + "</Domain></CycloneDDS>")


def test_security_files_are_checked(tmp_path):
    enclave = _enclave(tmp_path / "enclave")
    (enclave / "permissions.p7s").unlink()
    with pytest.raises(InvalidInputError, match="lacks permissions.p7s"):
        Security.from_enclave(enclave)
    with pytest.raises(InvalidInputError, match="no such directory"):
        Security.from_enclave(tmp_path / "nowhere")
    files = {f: enclave / n for f, n in ENCLAVE_FILES.items()}
    with pytest.raises(InvalidInputError, match="security permissions: no such file"):
        Security(**files)
    (enclave / "permissions.p7s").write_text("")
    with pytest.raises(InvalidInputError, match="lacks libdds_security_auth.so"):
        Security(**files, plugins=tmp_path)
    with pytest.raises(InvalidInputError, match="enclave or the files, not both"):
        Security.from_dict({"enclave": str(enclave), "governance": "g.p7s"})


def test_the_bridge_config_takes_security_relative_to_its_file(tmp_path):
    _enclave(tmp_path / "keys" / "bridge")
    path = tmp_path / "bridge.toml"
    path.write_text('[security]\nenclave = "keys/bridge"\nplugins = "lib"\n')
    _plugins(tmp_path / "lib")
    config = BridgeConfig.from_toml(path)
    assert config.security == Security.from_enclave(tmp_path / "keys" / "bridge", tmp_path / "lib")
    files = "".join(f'{f} = "keys/bridge/{n}"\n' for f, n in ENCLAVE_FILES.items())
    path.write_text("[security]\n" + files)
    assert (
        BridgeConfig.from_toml(path).security.governance == tmp_path / "keys/bridge/governance.p7s"
    )
    assert BridgeConfig().security is None


def test_without_plugins_the_error_says_why(tmp_path):
    if transport.find_security_plugins() is not None:
        pytest.skip("this process's Cyclone DDS has the security plugins")
    security = Security.from_enclave(_enclave(tmp_path / "enclave"))
    with pytest.raises(InvalidInputError, match="no security plugins") as info:
        loopback_config(security=security)
    assert "PyPI wheel" in str(info.value)
