"""The MAVLink Gimbal Protocol v2 device (firmware_c/mavlink/gimbal_mav.c) against pymavlink, in
process through cffi, millisecond by millisecond: discovery, information, the status stream and
its interval, every frame rule of GIMBAL_DEVICE_SET_ATTITUDE (the legacy ones PX4 and ArduPilot
send included), targeting, and the byte parser fed garbage (random bytes, false start bytes,
truncated frames, bad checksums) between valid frames. Seeded."""
import math

import numpy as np
import pytest

from gimbalgen import abi
from tests import mavlink_util as mu

F = abi.flag
DEV_SYS = 1


@pytest.fixture(scope="module")
def dev(tmp_path_factory):
    pytest.importorskip("pymavlink")
    return mu.build_device(tmp_path_factory.mktemp("mav"))


class Device:
    """One device, its clock, and a pymavlink manager talking to it."""

    def __init__(self, dev, sysid=DEV_SYS):
        self.ffi, self.lib = dev
        self.m = self.ffi.new("gimbal_mav*")
        self.lib.gimbal_mav_init(self.m, sysid)
        self.r = self.ffi.new("gimbal_mav_report*")
        self.r.q[0:4] = [1, 0, 0, 0]
        self.r.ready = 1
        self.r.pitch_min, self.r.pitch_max = -math.pi / 2, math.pi / 4
        self.buf = self.ffi.new("uint8_t[]", self.lib.GIMBAL_MAV_TX_MAX)
        self.inp = self.ffi.new("gimbal_follow_input*")
        self.ms = 0
        self.common, self.mav = mu.client(system=1, component=1)
        self.out = []                      # (ms, message) the device sent

    def send(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.feed(data)
        return data

    def feed(self, data: bytes) -> None:
        self.lib.gimbal_mav_rx(self.m, data, len(data))

    def run(self, ms: int) -> list:
        """ms milliseconds of gimbal_mav_tx; returns what was sent meanwhile."""
        new = []
        for _ in range(ms):
            n = self.lib.gimbal_mav_tx(self.m, self.ms, self.r, self.buf,
                                       self.lib.GIMBAL_MAV_TX_MAX)
            if n:
                for msg in self.mav.parse_buffer(bytes(self.ffi.buffer(self.buf, n))) or []:
                    new.append((self.ms, msg))
            self.ms += 1
        self.out += new
        return new

    def take(self):
        """gimbal_mav_operator into a fresh input: (command bits, ext_q, ext_rate)."""
        self.inp.command = 0
        self.inp.ext_q[0:4] = [7.0] * 4
        self.inp.ext_rate[0:3] = [7.0] * 3
        self.lib.gimbal_mav_operator(self.m, self.inp)
        return int(self.inp.command), np.array(list(self.inp.ext_q)), np.array(
            list(self.inp.ext_rate))

    def set_attitude(self, flags, q, rates=(math.nan,) * 3, target=(DEV_SYS, 154)):
        return self.common.MAVLink_gimbal_device_set_attitude_message(
            target[0], target[1], flags, list(q), *rates)

    def command(self, cmd, *params, target=(DEV_SYS, 154)):
        p = list(params) + [0.0] * (7 - len(params))
        return self.common.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p)


def names(sent):
    return [m.get_type() for _, m in sent]


def test_heartbeat_at_1hz_as_a_gimbal(dev):
    d = Device(dev)
    sent = d.run(3500)
    hb = [(t, m) for t, m in sent if m.get_type() == "HEARTBEAT"]
    assert [t for t, _ in hb] == [0, 1000, 2000, 3000]
    for _, m in hb:
        assert m.type == d.common.MAV_TYPE_GIMBAL and m.get_srcComponent() == 154
        assert m.get_srcSystem() == DEV_SYS and m.system_status == d.common.MAV_STATE_ACTIVE
    d.r.ready = 0
    hb = [m for _, m in d.run(1000) if m.get_type() == "HEARTBEAT"]
    assert hb[0].system_status == d.common.MAV_STATE_STANDBY


def test_information_and_ack_within_100ms(dev):
    d = Device(dev)
    d.run(5)
    d.send(d.command(d.common.MAV_CMD_REQUEST_MESSAGE, 283))
    t0 = d.ms
    sent = d.run(100)
    ack = [(t, m) for t, m in sent if m.get_type() == "COMMAND_ACK"]
    info = [(t, m) for t, m in sent if m.get_type() == "GIMBAL_DEVICE_INFORMATION"]
    assert len(ack) == 1 and len(info) == 1
    assert ack[0][1].command == d.common.MAV_CMD_REQUEST_MESSAGE
    assert ack[0][1].result == d.common.MAV_RESULT_ACCEPTED
    assert ack[0][1].target_system == 1 and ack[0][1].target_component == 1
    assert ack[0][0] - t0 <= 2 and info[0][0] - t0 <= 2
    m = info[0][1]
    assert m.vendor_name == "gimbalgen" and m.cap_flags & d.common.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK
    assert not m.cap_flags & d.common.GIMBAL_DEVICE_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME
    assert math.isclose(m.pitch_min, -math.pi / 2, rel_tol=1e-6)
    assert math.isclose(m.pitch_max, math.pi / 4, rel_tol=1e-6) and math.isnan(m.yaw_min)
    # an unknown message asked for, an unknown command: refused, not ignored
    d.send(d.command(d.common.MAV_CMD_REQUEST_MESSAGE, 33))
    d.send(d.command(d.common.MAV_CMD_DO_SET_MODE, 1))
    acks = [m for _, m in d.run(5) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [d.common.MAV_RESULT_UNSUPPORTED]   # the later one


def test_status_rate_and_interval(dev):
    d = Device(dev)
    d.run(10)
    sent = d.run(2000)
    st = [t for t, m in sent if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
    assert len(st) == 20 and set(np.diff(st)) == {100}
    for us, hz, result in ((20000, 50, "ACCEPTED"), (200000, 5, "ACCEPTED"),
                           (10000, 5, "DENIED"), (0, 10, "ACCEPTED"), (-1, 10, "DENIED")):
        d.send(d.command(d.common.MAV_CMD_SET_MESSAGE_INTERVAL, 285, us))
        sent = d.run(2000)
        acks = [m for _, m in sent if m.get_type() == "COMMAND_ACK"]
        assert acks[0].result == getattr(d.common, "MAV_RESULT_" + result), us
        st = [t for t, m in sent if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
        assert abs(len(st) - 2 * hz) <= 1, (us, len(st))


def test_status_content(dev):
    d = Device(dev)
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    d.r.q[0:4], d.r.rate[0:3], d.r.delta_yaw = list(q), [0.1, -0.2, 0.3], 1.25
    d.r.mode = F("GIMBAL_FOLLOW_MODE_PAN")
    s = [m for _, m in d.run(200) if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"][0]
    c = d.common
    assert np.allclose(s.q, q, atol=1e-7) and np.allclose(
        [s.angular_velocity_x, s.angular_velocity_y, s.angular_velocity_z], [0.1, -0.2, 0.3])
    assert math.isclose(s.delta_yaw, 1.25, rel_tol=1e-7) and math.isnan(s.delta_yaw_velocity)
    # exactly one YAW_IN flag; PAN: roll and pitch locked to the horizon, the yaw follows
    assert s.flags == (c.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME | c.GIMBAL_DEVICE_FLAGS_ROLL_LOCK
                       | c.GIMBAL_DEVICE_FLAGS_PITCH_LOCK)
    assert s.failure_flags == c.GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER
    assert s.target_system == 0 and s.target_component == 0


@pytest.mark.parametrize("status, follow, calibrating, expect", [
    ("GIMBAL_MEKF_REJECT_Q", "", 0, "ENCODER_ERROR"),
    ("GIMBAL_MEKF_FAULT_Q", "", 0, "ENCODER_ERROR"),
    ("GIMBAL_MEKF_NOT_READY", "", 0, "CALIBRATION_RUNNING"),
    ("", "", 1, "CALIBRATION_RUNNING"),
    ("GIMBAL_MEKF_DEGRADED", "", 0, "SOFTWARE_ERROR"),
    ("GIMBAL_STATUS_TAU_NONFINITE", "", 0, "SOFTWARE_ERROR"),
    ("", "GIMBAL_FOLLOW_CORRUPT", 0, "SOFTWARE_ERROR"),
    ("", "GIMBAL_FOLLOW_PITCH_LIMIT", 0, "AT_PITCH_LIMIT"),
    ("", "GIMBAL_FOLLOW_HOLD", 0, "COMMS_ERROR"),
    ("GIMBAL_STATUS_SATURATED", "GIMBAL_FOLLOW_EXTERNAL", 0, ""),
])
def test_failure_flags(dev, status, follow, calibrating, expect):
    d = Device(dev)
    d.send(d.set_attitude(0, [1, 0, 0, 0]))        # a manager: no NO_MANAGER
    d.r.status = F(status) if status else 0
    d.r.follow_status = F(follow) if follow else 0
    d.r.calibrating = calibrating
    want = getattr(d.common, "GIMBAL_DEVICE_ERROR_FLAGS_" + expect) if expect else 0
    assert d.lib.gimbal_mav_failure_flags(d.m, d.r) == want


def _ext_bits(yaw, pitch, roll):
    return (C["GIMBAL_FOLLOW_EXT_NEW"] | (C["GIMBAL_FOLLOW_EXT_YAW_VEHICLE"] if yaw else 0)
            | (C["GIMBAL_FOLLOW_EXT_PITCH_VEHICLE"] if pitch else 0)
            | (C["GIMBAL_FOLLOW_EXT_ROLL_VEHICLE"] if roll else 0))


C = {f.name: f.mask for f in abi.FOLLOW_COMMANDS}


@pytest.mark.parametrize("flags, vehicle", [
    (0, (1, 1, 1)),                      # ArduPilot, body frame: all relative to the vehicle
    (0x1C, (0, 0, 0)),                   # ArduPilot / PX4: ROLL|PITCH|YAW_LOCK, earth frame
    (0x0C, (1, 0, 0)),                   # PX4 yaw follow: ROLL|PITCH_LOCK
    (0x0C | 32, (1, 0, 0)),              # YAW_IN_VEHICLE_FRAME
    (0x0C | 64, (0, 0, 0)),              # YAW_IN_EARTH_FRAME
    (0x1C | 32, (1, 0, 0)),              # YAW_IN_* overrides YAW_LOCK
    (0x04 | 64, (0, 1, 0)),              # pitch relative to the vehicle
])
def test_set_attitude_frame_rules(dev, flags, vehicle):
    d = Device(dev)
    q = [math.cos(0.3), 0, math.sin(0.3), 0]
    d.send(d.set_attitude(flags, q, (0.1, math.nan, -0.2)))
    cmd, ext_q, ext_rate = d.take()
    assert cmd == _ext_bits(*vehicle)
    assert np.allclose(ext_q, q, atol=1e-7)
    assert ext_rate[0] == pytest.approx(0.1) and math.isnan(ext_rate[1])
    assert ext_rate[2] == pytest.approx(-0.2)
    assert d.take()[0] == 0                               # once per frame
    assert d.m.mgr_sysid == 1 and d.m.mgr_compid == 1


def test_set_attitude_rejections_and_neutral(dev):
    d = Device(dev)
    c = d.common
    both = c.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME | c.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
    d.send(d.set_attitude(both, [1, 0, 0, 0]))
    assert d.take()[0] == 0 and d.m.rx_rejected == 1
    # addressed to another gimbal: not taken
    d.send(d.set_attitude(0, [1, 0, 0, 0], target=(DEV_SYS, 155)))
    d.send(d.set_attitude(0, [1, 0, 0, 0], target=(2, 154)))
    assert d.take()[0] == 0
    # broadcast: taken; rate only (NaN q) passes as NaN
    d.send(d.set_attitude(0x1C, [math.nan] * 4, (0.0, 0.0, 0.5), target=(0, 0)))
    cmd, ext_q, ext_rate = d.take()
    assert cmd == _ext_bits(0, 0, 0) and np.all(np.isnan(ext_q)) and ext_rate[2] == 0.5
    # NEUTRAL (and RETRACT): one recenter while it lasts, then the stream again
    for _ in range(3):
        d.send(d.set_attitude(c.GIMBAL_DEVICE_FLAGS_NEUTRAL, [1, 0, 0, 0]))
    assert d.take()[0] == C["GIMBAL_FOLLOW_RECENTER"] and d.take()[0] == 0
    d.send(d.set_attitude(c.GIMBAL_DEVICE_FLAGS_RETRACT, [1, 0, 0, 0]))
    assert d.take()[0] == 0
    d.send(d.set_attitude(0x1C, [1, 0, 0, 0]))
    assert d.take()[0] == _ext_bits(0, 0, 0)


def _garbage(rng, frames, kind):
    if kind == "random":
        return rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8).tobytes()
    if kind == "start bytes":
        return bytes(rng.choice([0xFD, 0xFE], rng.integers(1, 40)).astype(np.uint8))
    f = frames[rng.integers(len(frames))]
    if kind == "truncated":
        return f[:rng.integers(1, len(f))]
    b = bytearray(f)                                   # a bad checksum (or payload)
    b[rng.integers(1, len(b))] ^= 1 << rng.integers(8)
    return bytes(b)


def test_parser_resynchronises_after_any_garbage(dev):
    """800 SET_ATTITUDE frames, each after a garbage block: every valid frame is taken, in order, none invented, each
    within GIMBAL_MAV_FRAME_MAX bytes of its end (the issue asks 280, MAVLink's longest frame);
    the parser's buffer never beyond GIMBAL_MAV_FRAME_MAX."""
    d = Device(dev)
    rng = np.random.default_rng(5)
    valid = [d.set_attitude(0x1C, [math.cos(a), 0, 0, math.sin(a)]).pack(d.mav)
             for a in np.linspace(0, 1, 8)]
    kinds = ("random", "start bytes", "truncated", "bad checksum")
    stream, ends, angles = bytearray(), [], []
    for i in range(800):
        stream += _garbage(rng, valid, kinds[i % 4])
        a = float(rng.uniform(-1, 1))
        stream += d.set_attitude(0x1C, [math.cos(a), 0, 0, math.sin(a)]).pack(d.mav)
        ends.append(len(stream))
        angles.append(a)
    stream += bytes(300)
    got = []
    for pos, byte in enumerate(stream):
        d.lib.gimbal_mav_rx(d.m, bytes([byte]), 1)
        assert d.m.rx_n <= d.lib.GIMBAL_MAV_FRAME_MAX
        cmd, q, _ = d.take()
        if cmd:
            got.append((pos + 1, math.atan2(q[3], q[0])))
    # a garbage frame is a copy of a valid one only where a bit flip missed: none here
    assert len(got) == len(angles), (len(got), len(angles))
    for (pos, a), end, want in zip(got, ends, angles):
        assert a == pytest.approx(want, abs=1e-6)
        assert end <= pos <= end + d.lib.GIMBAL_MAV_FRAME_MAX
    assert d.m.rx_bad_crc > 0 and d.m.rx_skipped > 0
