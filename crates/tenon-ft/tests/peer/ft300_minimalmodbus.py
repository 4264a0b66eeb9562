"""minimalmodbus + pyserial, as a Robotiq user's own script would talk to an FT 300, against
tenon's emulator. argv: the pty path, then the six wrench values the emulator serves.
Prints "ok <check>" per check and "PEER OK" at the end; exits non-zero on the first failure."""
import struct
import sys
import time

import minimalmodbus

port = sys.argv[1]
want = [float(v) for v in sys.argv[2:8]]


def check(cond, name):
    if not cond:
        print("FAILED", name, flush=True)
        sys.exit(1)
    print("ok", name, flush=True)


def crc16(data):
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


inst = minimalmodbus.Instrument(port, 9)
inst.serial.baudrate = 19200
inst.serial.bytesize = 8
inst.serial.parity = "N"
inst.serial.stopbits = 1
inst.serial.timeout = 0.3

regs = inst.read_registers(180, 6)
raw = [r - 65536 if r > 32767 else r for r in regs]
got = [raw[k] / (100.0 if k < 3 else 1000.0) for k in range(6)]
check(all(abs(a - b) < 1e-9 for a, b in zip(got, want)), "FC03 wrench registers %s" % got)
fw = inst.read_registers(500, 3)
check(fw[0] >> 8 == ord("F") and fw[0] & 0xFF == ord("T"), "firmware registers say FT")

inst.write_register(410, 0x0200, functioncode=16)
print("ok FC16 starts the stream", flush=True)
time.sleep(0.15)
data = inst.serial.read(4096)
frames = []
i = 0
while i + 16 <= len(data):
    f = data[i:i + 16]
    if f[:2] == b"\x20\x4e" and struct.unpack("<H", f[14:])[0] == crc16(f[:14]):
        frames.append(struct.unpack("<6h", f[2:14]))
        i += 16
    else:
        i += 1
check(len(frames) >= 5, "stream frames with valid CRCs (%d)" % len(frames))
v = frames[-1]
got = [v[k] / (100.0 if k < 3 else 1000.0) for k in range(6)]
check(all(abs(a - b) < 1e-9 for a, b in zip(got, want)), "stream values %s" % got)

inst.serial.write(b"\xff" * 50)
time.sleep(0.2)
inst.serial.reset_input_buffer()
regs = inst.read_registers(180, 6)
check(len(regs) == 6, "the jam returns it to Modbus")
print("PEER OK", flush=True)
