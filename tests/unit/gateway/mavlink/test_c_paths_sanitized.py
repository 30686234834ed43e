"""The C fast path (gateway/mavlink/_highres_imu.c, _datagrams.c and their _recv_batch.h;
align/_carry_sums.c, _frames.c)
under AddressSanitizer and UBSan: the modules built again with the sanitizers and fed hostile
input in a child process (mutated, truncated and padded frames, datagram lists that a tap
empties under the scan, payloads and header values in and out of range for the framer;
datagrams of any size from 0 to 65507 bytes from several senders, read with budgets from 0 up,
alone or with the IMU's frames decoded in the read;
arrays of any shape, type and stride, sequences of the wrong length or type, NaN and inf, for
the core's per-output arithmetic). Any out-of-bounds access, use after free or undefined
behaviour aborts the child. Skips where there is no C compiler or no sanitizer runtime."""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[4]
SOURCES = ROOT / "gateway" / "mavlink"

# the _highres_imu module built with the sanitizers (argv[1]), the seed (argv[2]), a framer
HIGHRES_PREAMBLE = r'''
import importlib.util, random, socket, sys, time
import numpy as np
spec = importlib.util.spec_from_file_location("_highres_imu", sys.argv[1])
h = importlib.util.module_from_spec(spec); spec.loader.exec_module(h)
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.codec import Packer
ml = dialect.load(); hri = ml.MAVLink_highres_imu_message
rng = random.Random(int(sys.argv[2]))
pk = Packer(1, 1)
'''

HARNESS = HIGHRES_PREAMBLE + r'''
def frame(k):
    vals = [rng.gauss(0, 1) for _ in range(6)]
    tail = [0.0] * 7 if rng.random() < 0.5 else [rng.random() for _ in range(7)]
    return pk.pack(hri(k, *vals, *tail, rng.choice([0x3F, 0x1FFF, 0]), rng.choice([0, 0, 1])))
rows = 0
for it in range(int(sys.argv[3])):
    def on_ident(s, c, i):  # (the contract: lock on by setting ``lock``, then say True)
        if rng.random() < 0.5:
            r.lock = (s, c, i)
            return True
        return rng.random() < 0.1  # (a True that did not lock: nothing may be added)
    r = h.HighresImuRows(hri.id, hri.unpacker.size, hri.crc_extra, (1, 0, 2), (1.0, 1.0, -1.0),
                         rng.random() < 0.5, on_ident)
    if rng.random() < 0.5:
        r.lock = (1, 1, 0)
    data = bytearray(b"".join(frame(k) for k in range(rng.randrange(1, 5))))
    for _ in range(rng.randrange(0, 4)):
        op = rng.random()
        if op < 0.4 and data:
            data[rng.randrange(len(data))] = rng.randrange(256)
        elif op < 0.7:
            data = data[:rng.randrange(0, len(data) + 1)]
        else:
            data += bytes(rng.randrange(256) for _ in range(rng.randrange(0, 30)))
    c = {"frames": 0, "accepted": 0}
    def raising_tap(f):
        if rng.random() < 0.1:
            raise ValueError("tap")
    try:
        end = r.scan(bytes(data), rng.randrange(0, 3), c, raising_tap if rng.random() < 0.5 else None)
        assert 0 <= end <= max(len(data), 2)
    except ValueError:
        pass
    chunks = [("a" if rng.random() < 0.9 else "b", bytes(x))
              for x in (data, frame(1), frame(2)[:rng.randrange(0, 60)], b"", b"\xfd")]
    rng.shuffle(chunks)
    def tap(f):
        if rng.random() < 0.1:
            chunks.clear()  # a callback that changes the list under the scan
        if rng.random() < 0.05:
            raise ValueError("tap")
    try:
        assert 0 <= r.scan_datagrams(chunks, 0, "a", c, tap) <= 5
    except ValueError:
        pass
    assert c["frames"] == c["accepted"]
    w = r.waiting
    out = np.empty((w, 7))
    assert r.take(out) == w
    rows += w
    # the framer of our own payloads: any payload, header values in and out of their fields
    vals = [rng.choice([0, 1, 255, 256, -1, 1 << 24, (1 << 24) - 1, 1 << 70, rng.randrange(1 << 16)]) for _ in range(6)]
    pl = rng.choice([bytes(data[:300]), b"", bytes(rng.randrange(0, 260)), memoryview(bytes(data)), "x", None])
    try:
        f = h.frame_v2(pl, *vals)
        assert 13 <= len(f) <= 10 + 255 + 2 and f[0] == 0xFD
    except (ValueError, TypeError, OverflowError):
        pass
print("ok", rows)
'''

DATAGRAMS_HARNESS = r'''
import importlib.util, random, socket, sys, time
spec = importlib.util.spec_from_file_location("_datagrams", sys.argv[1])
d = importlib.util.module_from_spec(spec); spec.loader.exec_module(d)
rng = random.Random(int(sys.argv[2]))
rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
rx.bind(("127.0.0.1", 0)); rx.setblocking(False)
txs = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
got = sent = 0
for it in range(int(sys.argv[3])):
    if it % 50 == 0:  # the kernel's receive stamps (control messages) on and off
        rx.setsockopt(socket.SOL_SOCKET, 35, (it // 50) % 2)  # (SO_TIMESTAMPNS)
    for _ in range(rng.randrange(0, 5)):  # (<= 4 x 64 KiB waiting: within any receive buffer)
        n = rng.choice([0, 1, 12, 75, 1500, rng.randrange(65508)])
        rng.choice(txs).sendto(rng.randbytes(n), rx.getsockname())
        sent += 1
    out, nbytes, refused, error, full, arrival = d.recv_all(rx.fileno(), rng.choice([0, 1, 3, 4096]))
    assert error == 0 and nbytes == sum(len(x) for _, x in out) and all(a[0] == "127.0.0.1" for a, _ in out)
    assert (arrival <= time.monotonic() + 1e-3) if out and (it // 50) % 2 else arrival != arrival
    got += len(out)
    time.sleep(0.001)
    got += len(d.recv_all(rx.fileno(), 1 << 20)[0])
time.sleep(0.05)
got += len(d.recv_all(rx.fileno(), 1 << 20)[0])
assert got == sent, (got, sent)
print("ok", got)
'''


# Rows.recv_scan: the IMU port's read and decode in one call, on a real socket, with the
# datagrams of DATAGRAMS_HARNESS and HARNESS mixed (IMU frames mutated or not, random bytes of
# any size) from three senders, any of them the IMU's, the stamps on and off, budgets from 0
RECV_SCAN_HARNESS = HIGHRES_PREAMBLE + r"""
def frame(k):
    return pk.pack(hri(k, *[rng.gauss(0, 1) for _ in range(6)], *([0.0] * 7), 0x3F, rng.choice([0, 0, 1])))
rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
rx.bind(("127.0.0.1", 0)); rx.setblocking(False)
txs = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
for t in txs:
    t.bind(("127.0.0.1", 0))
r = h.HighresImuRows(hri.id, hri.unpacker.size, hri.crc_extra, (1, 0, 2), (1.0, 1.0, -1.0), True,
                     lambda s, c, i: False)
r.lock = (1, 1, 0)
c = {"frames": 0, "accepted": 0}
got = sent = taken_all = 0
for it in range(int(sys.argv[3])):
    if it % 50 == 0:
        rx.setsockopt(socket.SOL_SOCKET, 35, (it // 50) % 2)  # (SO_TIMESTAMPNS)
    sid = txs[rng.randrange(3)].getsockname() if rng.random() < 0.9 else ("127.0.0.1", 1)
    for _ in range(rng.randrange(0, 8)):
        d = bytearray(frame(it))
        op = rng.random()
        if op < 0.15 and d:
            d[rng.randrange(len(d))] = rng.randrange(256)
        elif op < 0.25:
            d = d[:rng.randrange(0, len(d) + 1)]
        elif op < 0.3:
            d = rng.randbytes(rng.choice([0, 1, 12, 75, 1500, rng.randrange(65508)]))
        rng.choice(txs).sendto(bytes(d), rx.getsockname())
        sent += 1
    rest, nbytes, refused, error, full, arrival, taken = r.recv_scan(rx.fileno(), rng.choice([0, 1, 3, 4096]), sid, c,
                                                                      None if rng.random() < 0.5 else (lambda f: None))
    assert error == 0 and taken >= 0 and all(a[0] == "127.0.0.1" for a, _ in rest)
    assert nbytes >= sum(len(x) for _, x in rest)
    got += len(rest) + taken
    taken_all += taken
    if rng.random() < 0.3:
        w = r.waiting
        assert r.take(np.empty((w, 7))) == w
time.sleep(0.05)
rest, _, _, _, _, _, taken = r.recv_scan(rx.fileno(), 1 << 20, ("127.0.0.1", 1), c, None)
got += len(rest) + taken
assert got == sent, (got, sent)
assert c["frames"] == c["accepted"] == taken_all + taken
def raising(f):  # a tap that raises: the frames before it counted, no crash, no leak of the read
    if rng.random() < 0.3:
        raise ValueError("tap")
for it in range(50):
    for _ in range(rng.randrange(1, 6)):
        txs[0].sendto(frame(it), rx.getsockname())
    try:
        r.recv_scan(rx.fileno(), 4096, txs[0].getsockname(), c, raising)
    except ValueError:
        pass
print("ok", got)
"""

ALIGN_HARNESS = r"""
import importlib.util, math, random, sys
import numpy as np
def load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)
    return m
mod = load(sys.argv[4], sys.argv[1])
rng = random.Random(int(sys.argv[2])); nrng = np.random.default_rng(int(sys.argv[2]))
def some_array(shape):  # mostly an array of shape (float64, maybe strided, a NaN or an inf), else junk
    if rng.random() < 0.15:
        shape = rng.choice([(4, 4), (3,), (0, 3), (rng.randrange(0, 40), 3), (rng.randrange(0, 40),), (2, 3, 3)])
    big = tuple(2 * d for d in shape)
    a = nrng.normal(0, 1, big)[tuple(slice(None, None, 2) for _ in shape)] if rng.random() < 0.3 else nrng.normal(0, 1, shape)
    if rng.random() < 0.2 and a.size:
        a.flat[rng.randrange(a.size)] = rng.choice([math.nan, math.inf, -math.inf])
    k = rng.random()
    if k < 0.1 and a.ndim == 2 and a.shape[0] == a.shape[1]:
        a = a.T
    elif k < 0.13:
        a = a.astype(np.float32)
    elif k < 0.16:
        a = a.tolist()
    return a
def some_seq(n):  # mostly n floats (some NaN, inf, signed zeros), else junk
    k = rng.random()
    if k < 0.05:
        return None
    if k < 0.1:
        return tuple(rng.random() for _ in range(rng.choice([0, n - 1, n + 1])))
    if k < 0.12:
        return ("x",) * n
    if k < 0.14:
        return 7
    return tuple(rng.choice([rng.gauss(0, 1), rng.gauss(0, 1), math.nan, math.inf, 0.0, -0.0]) for _ in range(n))
def some_rows():
    k = rng.random()
    if k < 0.05:
        return None
    if k < 0.1:
        return (some_seq(3),) * rng.choice([2, 4])
    return tuple(some_seq(3) if rng.random() < 0.1 else tuple(rng.gauss(0, 1) for _ in range(3)) for _ in range(3))
calls = 0
for it in range(int(sys.argv[3])):
    try:
        if sys.argv[4] == "_frames":
            r = mod.mavlink_attitude_rates(some_array((3, 3)), some_array((3, 3)), some_seq(3),
                                           rng.choice([(1, 0, 2)] * 8 + [(0, 1, 3), (-1, 0, 0), (1, 0), "abc"]),
                                           rng.choice([(1.0, 1.0, -1.0)] * 8 + [(1.0,), None]))
            assert len(r) == 10
        else:
            f = rng.randrange(3)
            if f < 2:
                n = rng.randrange(0, 40)
                a = some_array((n, 3))
                t = np.cumsum(nrng.random(n)) if rng.random() < 0.9 else some_array((n,))
                if f == 0:
                    r = mod.coning_sums(t, a, *[rng.gauss(0, 1) for _ in range(10)])
                else:
                    r = mod.rows_clean(t, a, 0.0, rng.choice([0.5, math.inf, math.nan]), rng.choice([1.0, math.inf]))
            else:
                r = mod.carry_dcm(some_seq(4), some_seq(3), some_seq(3), rng.choice([0.0, 0.01, math.nan]),
                                  rng.uniform(0, 900), some_rows(), some_rows(), some_rows(), some_rows(), 7.29e-5)
        calls += 1
    except (ValueError, TypeError, OverflowError):
        pass
print("ok", calls)
"""


def _runtime(name: str):
    cc = shutil.which("gcc")
    if cc is None:
        return None
    p = subprocess.run([cc, f"-print-file-name={name}"], capture_output=True, text=True).stdout.strip()
    return p if os.path.isabs(p) and os.path.exists(p) else None


def test_c_paths_are_clean_under_address_and_undefined_behaviour_sanitizers(tmp_path):
    asan, ubsan = _runtime("libasan.so"), _runtime("libubsan.so")
    include = sysconfig.get_paths()["include"]
    if asan is None or ubsan is None or not (Path(include) / "Python.h").exists():
        pytest.skip("needs gcc with libasan and libubsan, and Python's headers")
    env = dict(os.environ, LD_PRELOAD=f"{asan}:{ubsan}", ASAN_OPTIONS="detect_leaks=0:abort_on_error=1")
    for name, src, harness_text, iterations in (("_highres_imu", SOURCES, HARNESS, "4000"),
                                                ("_datagrams", SOURCES, DATAGRAMS_HARNESS, "600"),
                                                ("_highres_imu", SOURCES, RECV_SCAN_HARNESS, "600"),
                                                ("_carry_sums", ROOT / "align", ALIGN_HARNESS, "6000"),
                                                ("_frames", ROOT / "align", ALIGN_HARNESS, "6000")):
        so = tmp_path / (name + sysconfig.get_config_var("EXT_SUFFIX"))
        subprocess.run(["gcc", "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=undefined",
                        "-fno-omit-frame-pointer", "-std=c11", "-D_DEFAULT_SOURCE", "-fPIC", "-shared", f"-I{include}",
                        str(src / f"{name}.c"), "-o", str(so), "-lm"], check=True)
        harness = tmp_path / f"{name}_harness.py"
        harness.write_text(harness_text)
        for seed in (1, 2):
            r = subprocess.run([sys.executable, str(harness), str(so), str(seed), iterations, name], env=env,
                               capture_output=True, text=True, timeout=300)
            assert r.returncode == 0 and r.stdout.startswith("ok"), (name, r.stderr[-3000:])
            assert int(r.stdout.split()[1]) > 1000  # (the fuzz reached the rows / datagrams, not only rejections)
