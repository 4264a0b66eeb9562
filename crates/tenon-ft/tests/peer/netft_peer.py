"""The PyPI `netft` package (2.0.1) against tenon's Net F/T emulator on 127.0.0.1:49152.
argv: the six wrench values, in counts, that the emulator serves. Prints "ok <check>" per
check and "PEER OK" at the end; exits non-zero on the first failure."""
import sys
import time

import NetFT

want = [int(v) for v in sys.argv[1:7]]


def check(cond, name):
    if not cond:
        print("FAILED", name, flush=True)
        sys.exit(1)
    print("ok", name, flush=True)


s = NetFT.Sensor("127.0.0.1")
m = s.getMeasurement()
check(list(m) == want, "getMeasurement returns the raw counts %s" % (m,))
check(list(s.getForce()) == want[:3], "getForce")
check(list(s.getTorque()) == want[3:], "getTorque")
s.startStreaming()
time.sleep(0.2)
check(list(s.measurement()) == want, "streaming measurement")
s.stopStreaming()
time.sleep(0.1)
mean = s.tare(n=10)
check([round(v) for v in mean] == want, "tare averages 10 samples")
s.zero()
print("PEER OK", flush=True)
