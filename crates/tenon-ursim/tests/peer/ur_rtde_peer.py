"""The unmodified ur_rtde Python package against tenon-ursim on 127.0.0.1.

Run by tests/ur_rtde_peer.rs with the emulator on the default ports (ur_rtde has no port
parameters for the dashboard and script servers). Prints one "ok <check>" line per check and
exits non-zero on the first failure.
"""
import socket
import struct
import sys
import time

import rtde_control
import rtde_receive

HOST = "127.0.0.1"


def ok(name):
    print("ok", name, flush=True)


def check(cond, name):
    if not cond:
        print("FAILED", name, flush=True)
        sys.exit(1)
    ok(name)


def raw_setup(names, kind=b"O", frequency=125.0):
    """An independent RTDE client from the guide's byte layout, protocol 2."""
    s = socket.create_connection((HOST, 30004), timeout=2)
    s.sendall(struct.pack(">HBH", 5, ord("V"), 2))
    size, t = struct.unpack(">HB", s.recv(3))
    accepted = s.recv(size - 3)
    assert t == ord("V") and accepted == b"\x01", (t, accepted)
    body = ",".join(names).encode()
    if kind == b"O":
        body = struct.pack(">d", frequency) + body
    s.sendall(struct.pack(">HB", 3 + len(body), kind[0]) + body)
    size, t = struct.unpack(">HB", s.recv(3))
    payload = b""
    while len(payload) < size - 3:
        payload += s.recv(size - 3 - len(payload))
    recipe_id = payload[0]
    types = payload[1:].decode().split(",")
    return s, recipe_id, types


r = rtde_receive.RTDEReceiveInterface(HOST)
pose = r.getActualTCPPose()
check(len(pose) == 6 and all(abs(v) < 10 for v in pose), "getActualTCPPose")
check(len(r.getActualTCPForce()) == 6, "getActualTCPForce")
check(len(r.getActualQ()) == 6, "getActualQ")
check(len(r.getTargetTCPPose()) == 6, "getTargetTCPPose")
check(r.getRobotMode() == 7, "getRobotMode == RUNNING")
check(r.getSafetyMode() == 1, "getSafetyMode == NORMAL")
t0 = r.getTimestamp()
time.sleep(0.05)
check(r.getTimestamp() > t0, "getTimestamp advances")

c = rtde_control.RTDEControlInterface(HOST)
check(c.isConnected(), "RTDEControlInterface connects and starts the program")
check(r.getRuntimeState() == 2, "getRuntimeState == PLAYING")

start = r.getActualTCPPose()
target = list(start)
target[2] -= 0.005
check(c.moveL(target, 0.05, 0.5), "moveL returns True")
now = r.getActualTCPPose()
check(abs(now[2] - target[2]) < 1e-4, "moveL arrives (%.6f vs %.6f)" % (now[2], target[2]))

far = list(target)
far[2] -= 0.02
check(c.moveL(far, 0.02, 0.5, True), "moveL async returns at once")
time.sleep(0.2)
c.stopL(2.0)
time.sleep(0.05)
z = r.getActualTCPPose()[2]
check(far[2] + 1e-3 < z < target[2] - 1e-4, "stopL stops an async moveL on the way (z %.6f)" % z)

before = r.getActualTCPPose()[2]
check(c.speedL([0, 0, 0.01, 0, 0, 0], 0.5, 0.0), "speedL returns True")
time.sleep(0.3)
c.speedStop()
time.sleep(0.05)
check(r.getActualTCPPose()[2] > before + 1e-3, "speedL moves the tool up")

servo = r.getActualTCPPose()
for _ in range(100):
    t_start = c.initPeriod()
    servo[0] += 2e-5
    c.servoL(servo, 0.1, 0.1, 0.002, 0.1, 300)
    c.waitPeriod(t_start)
c.servoStop()
time.sleep(0.05)
check(abs(r.getActualTCPPose()[0] - servo[0]) < 1e-4, "servoL tracks its targets")

check(c.zeroFtSensor(), "zeroFtSensor returns True")
time.sleep(0.05)
f = r.getActualTCPForce()
check(all(abs(v) < 0.5 for v in f[:3]), "zeroed force is near zero %s" % (f[:3],))

# NOT_FOUND: through ur_rtde itself, and through the independent client.
try:
    rtde_receive.RTDEReceiveInterface(HOST, -1.0, ["timestamp", "no_such_field"])
    check(False, "ur_rtde raises on an unknown field")
except RuntimeError as e:
    check("no_such_field" in str(e) or "not found" in str(e).lower(), "ur_rtde raises on an unknown field")
s, rid, types = raw_setup(["timestamp", "no_such_field"])
check(types == ["DOUBLE", "NOT_FOUND"], "raw client sees NOT_FOUND %s" % types)
s.close()

# IN_USE: the control interface owns input_int_register_0.
s, rid, types = raw_setup(["input_int_register_0"], kind=b"I")
check(types == ["IN_USE"] and rid == 0, "raw client sees IN_USE (id %d, %s)" % (rid, types))
s.close()
s, rid, types = raw_setup(["input_int_register_40"], kind=b"I")
check(types == ["INT32"] and rid == 1, "a free register gets recipe id 1")
s.close()

c.stopScript()
time.sleep(0.1)
check(r.getRuntimeState() != 2, "stopScript ends the program")
c.disconnect()
r.disconnect()
print("PEER OK", flush=True)
