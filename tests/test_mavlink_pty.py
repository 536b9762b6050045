"""pymavlink as the gimbal manager against the firmware's host build (firmware_c/host/mav_host.c:
gimbal_app_tick with its MAVLink device, 1 kHz of wall time) over a pty: discovery, information,
the status rate, a PX4-style and an ArduPilot-style SET_ATTITUDE stream frame for frame,
rate-only control, the timeout, and garbage on the line. The host build's sensors read a still
gimbal, so the set-point it logs (every 10 ms on stdout) is what the tests look at."""
import math
import os
import select
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from gimbalgen import abi, load_params
from gimbalgen import kinematics as kin
from gimbalgen.follow import camera_axes, euler_of
from tests import mavlink_util as mu

F = abi.flag
DEG = math.pi / 180


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    pytest.importorskip("pymavlink")
    build = tmp_path_factory.mktemp("fw")
    r = subprocess.run(["make", "-s", "-C", str(mu.FW), f"BUILD={build}", f"PYTHON={sys.executable}",
                        str(build / "host" / "mav_host")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return build / "host" / "mav_host"


def still_sample():
    """A still, level handle at the paper gimbal's nominal attitude, joints at 0."""
    r0 = np.array([math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0])
    R0 = kin.numeric(kin.quat_rotmat(r0))
    q = np.zeros(3)
    R03 = kin.numeric(kin.quat_rotmat(kin.PAPER.r03(q)))
    g = np.array([0, 0, 9.81])
    return np.concatenate([q, np.zeros(3), R0.T @ g, np.zeros(3), R03.T @ R0.T @ g])


class Session:
    """mav_host on a pty, pymavlink on its master side, the host build's log on a thread."""

    def __init__(self, exe, seconds: float):
        self.master, slave = os.openpty()
        path = os.ttyname(slave)
        args = [str(exe), path, str(int(seconds * 1000))] + [f"{v:.9g}" for v in still_sample()]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        os.close(slave)
        self.common, self.mav = mu.client(system=1, component=1)
        self.log, self.msgs = [], []          # (ms, fields), (wall s, message)
        self.t0 = time.monotonic()
        threading.Thread(target=self._read_log, daemon=True).start()

    def _read_log(self):
        for line in self.proc.stdout:
            w = line.split()
            self.log.append((time.monotonic(), [float(x) for x in w]))

    def pump(self, seconds: float) -> list:
        """Read the line for this long; returns the messages that came."""
        end, new = time.monotonic() + seconds, []
        while time.monotonic() < end:
            r, _, _ = select.select([self.master], [], [], max(0.0, end - time.monotonic()))
            if not r:
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:
                break
            for m in self.mav.parse_buffer(data) or []:
                new.append((time.monotonic(), m))
        self.msgs += new
        return new

    def send(self, msg) -> None:
        os.write(self.master, msg.pack(self.mav))

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def wait_for(self, kind: str, timeout: float):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, m in self.pump(0.01):
                if m.get_type() == kind:
                    return t, m
        raise AssertionError(f"no {kind} within {timeout} s")

    def set_attitude(self, flags, q, rates=(math.nan,) * 3):
        return self.common.MAVLink_gimbal_device_set_attitude_message(1, 154, flags, list(q),
                                                                        *rates)

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        return self.common.MAVLink_command_long_message(1, 154, cmd, 0, *p)

    def last(self):
        """The host build's latest log line as a dict."""
        f = self.log[-1][1]
        return dict(ms=f[0], status=int(f[1]), follow=int(f[2]), r3d=np.array(f[3:7]),
                    w3d=np.array(f[7:10]), tau=np.array(f[10:13]), frames=int(f[13]),
                    bad_crc=int(f[14]), skipped=int(f[15]), rejected=int(f[16]))

    def close(self):
        self.proc.kill()
        self.proc.wait(10)
        os.close(self.master)


@pytest.fixture
def session(exe):
    s = []

    def start(seconds):
        s.append(Session(exe, seconds))
        return s[-1]
    yield start
    for x in s:
        x.close()


M_PAPER = camera_axes(load_params())


def angles(r3d):
    """(yaw, pitch, roll) of the set-point's FRD axes in W (docs/follow.md)."""
    R = np.diag([1.0, -1.0, -1.0]) @ kin.numeric(kin.quat_rotmat(r3d)) @ M_PAPER
    a, _ = euler_of(R)
    return np.array(a).ravel()


def q_of(yaw, pitch, roll):
    R = kin.numeric(kin.rot_z(yaw)) @ kin.numeric(kin.rot_y(pitch)) @ kin.numeric(kin.rot_x(roll))
    return kin.rotmat_to_quat(R)


def test_discovery_heartbeat_and_information(session):
    s = session(4.0)
    t_hb, hb = s.wait_for("HEARTBEAT", 1.5)
    assert hb.type == s.common.MAV_TYPE_GIMBAL and hb.get_srcComponent() == 154
    # ArduPilot asks for the information once a second until it comes
    s.send(s.command(s.common.MAV_CMD_REQUEST_MESSAGE, 283))
    t_req = time.monotonic()
    got = {}
    while len(got) < 2 and time.monotonic() - t_req < 1.0:
        for t, m in s.pump(0.005):
            if m.get_type() in ("COMMAND_ACK", "GIMBAL_DEVICE_INFORMATION"):
                got.setdefault(m.get_type(), (t, m))
    assert set(got) == {"COMMAND_ACK", "GIMBAL_DEVICE_INFORMATION"}
    assert got["COMMAND_ACK"][1].result == s.common.MAV_RESULT_ACCEPTED
    assert max(t for t, _ in got.values()) - t_req < 0.1
    s.pump(2.2)
    hbs = [t for t, m in s.msgs if m.get_type() == "HEARTBEAT"]
    assert len(hbs) >= 3 and all(0.8 < d < 1.2 for d in np.diff(hbs))


def test_status_rate_default_and_50hz(session):
    s = session(6.0)
    s.wait_for("GIMBAL_DEVICE_ATTITUDE_STATUS", 1.5)
    t0 = time.monotonic()
    n = sum(m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" for _, m in s.pump(2.0))
    assert 17 <= n <= 23, n                               # 10 Hz
    st = [m for _, m in s.msgs if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"][-1]
    assert st.flags & s.common.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    assert not st.flags & s.common.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
    assert abs(np.linalg.norm(st.q) - 1) < 1e-5
    s.send(s.command(s.common.MAV_CMD_SET_MESSAGE_INTERVAL, 285, 20000))
    s.wait_for("COMMAND_ACK", 0.5)
    s.pump(0.1)
    n = sum(m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" for _, m in s.pump(2.0))
    assert 90 <= n <= 110, n                              # 50 Hz
    assert time.monotonic() - t0 < 5.5


def _stream(s, seconds, hz, frame):
    """Frames at hz for this long (frame(t) -> message), reading the line meanwhile."""
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        s.send(frame(k / hz))
        k += 1
        s.pump(max(0.0, t0 + k / hz - time.monotonic()))
    return k


def test_px4_style_stream_points_the_camera(session):
    """PX4 (output_mavlink.cpp): 20 Hz, only the LOCK flags (here ROLL|PITCH: the yaw follows
    the vehicle), an attitude each frame. Pitch -30 deg, yaw 20 deg from the handle."""
    s = session(5.0)
    s.wait_for("HEARTBEAT", 1.5)
    s.pump(0.3)                                      # READY
    flags = s.common.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | s.common.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
    q = q_of(20 * DEG, -30 * DEG, 0.0)
    _stream(s, 2.0, 20, lambda t: s.set_attitude(flags, q))
    last = s.last()
    assert last["follow"] & F("GIMBAL_FOLLOW_EXTERNAL") and not last["status"] & (1 << 30)
    # the handle's heading: the still sample's, 0 (level at the nominal attitude)
    yaw, pitch, roll = angles(last["r3d"])
    assert abs(pitch + 30 * DEG) < 0.05 * DEG and abs(roll) < 0.05 * DEG
    assert abs(np.angle(np.exp(1j * (yaw - 20 * DEG)))) < 0.05 * DEG, np.degrees([yaw, pitch])
    st = [m for _, m in s.msgs if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"][-1]
    assert st.target_system == 1 and not st.failure_flags & \
        s.common.GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER
    assert st.flags & flags == flags


def test_ardupilot_style_rate_stream_and_timeout(session):
    """ArduPilot (AP_Mount_MAVLink.cpp): ~50 Hz, flags ROLL|PITCH|YAW_LOCK (0x1C), rate-only
    frames (q NaN): a yaw rate of 0.2 rad/s pans the set-point at that rate; then the stream
    stops: after the 1 s timeout the set-point holds (HOLD), the torque not zeroed."""
    s = session(7.0)
    s.wait_for("HEARTBEAT", 1.5)
    s.pump(0.3)
    _stream(s, 2.0, 50, lambda t: s.set_attitude(0x1C, [math.nan] * 4, (0.0, 0.0, 0.2)))
    t_end, during = time.monotonic(), s.last()
    rows = [f for _, f in s.log[-60:]]
    ms = np.array([r[0] for r in rows])
    yaw = np.unwrap([angles(np.array(r[3:7]))[0] for r in rows])
    rate = np.polyfit(ms / 1000, yaw, 1)[0]
    assert abs(rate - 0.2) < 0.01, rate
    assert during["follow"] & F("GIMBAL_FOLLOW_EXTERNAL")
    s.pump(max(0.0, t_end + 1.6 - time.monotonic()))
    last = s.last()
    assert last["follow"] & F("GIMBAL_FOLLOW_HOLD")
    r_hold = last["r3d"]
    s.pump(0.5)
    assert np.abs(s.last()["r3d"] - r_hold).max() < 1e-6
    assert np.all(np.isfinite(s.last()["tau"])) and np.abs(s.last()["tau"]).max() > 0
    st = [m for _, m in s.msgs if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"][-1]
    assert st.failure_flags & s.common.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR


def test_garbage_on_the_line(session):
    """Random bytes, false start bytes, truncated frames and bad checksums before a command:
    the device answers it, and its counters saw the garbage."""
    s = session(4.0)
    s.wait_for("HEARTBEAT", 1.5)
    rng = np.random.default_rng(9)
    frame = s.command(s.common.MAV_CMD_REQUEST_MESSAGE, 283).pack(s.mav)
    bad = bytearray(frame)
    bad[12] ^= 0x10
    junk = (rng.integers(0, 256, 2000).astype(np.uint8).tobytes() + b"\xfd\xfe\xfd\xfe"
            + frame[:20] + bytes(bad) + b"\xfd" * 30)
    for k in range(0, len(junk), 256):
        s.write(junk[k:k + 256])
        s.pump(0.01)
    s.write(frame)
    _, ack = s.wait_for("COMMAND_ACK", 0.5)
    assert ack.result == s.common.MAV_RESULT_ACCEPTED
    s.pump(0.1)
    last = s.last()
    assert last["bad_crc"] >= 2 and last["skipped"] >= 1000 and last["frames"] >= 1
