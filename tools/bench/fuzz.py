"""The decoder fuzz of ``rocketalign bench-mavlink --fuzz N``: hostile bytes and hostile field
values through every input path of a real in-process Gateway (hypothesis, or atheris when it
is installed), with the invariants checked after each input."""

from __future__ import annotations

import multiprocessing as mp
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path



_FUZZ_GW = None


def fuzz_gateway():
    """A real Gateway (IMU on an ephemeral loopback port, no ground-station sockets needed)."""
    global _FUZZ_GW
    if _FUZZ_GW is None:
        from ...config import Config
        from ...gateway.loop import Gateway

        cfg = Config()
        cfg.gateway.statustext_min_interval_s = 0.0
        _FUZZ_GW = Gateway(cfg, ["udpin:127.0.0.1:0"], ["udpin:127.0.0.1:0"])  # no peers: replies go nowhere
    return _FUZZ_GW


def _structured(gw, data: bytes) -> bytes:
    """Valid frames with hostile field values, built from the fuzz bytes."""
    ml, mav = gw.ml, gw.packer.mav
    kind = data[0] % 7
    raw = data[1:] + bytes(64)
    f = struct.unpack_from("<7f", raw, 0)
    i = struct.unpack_from("<4H", raw, 28)
    name = raw[36:52].split(b"\x00")[0]
    if kind == 0:
        msg = mav.param_set_encode(1, 1, name, f[0], i[0] & 0xFF)
    elif kind == 1:
        msg = mav.command_long_encode(1, 1, i[0], i[1] & 0xFF, *f)
    elif kind == 2:
        msg = mav.command_int_encode(1, 1, i[0] & 0xFF, i[1], 0, 0, f[0], f[1], f[2], f[3],
                                     struct.unpack_from("<i", raw, 0)[0], struct.unpack_from("<i", raw, 4)[0], f[6])
    elif kind == 3:
        msg = mav.param_request_read_encode(1, 1, name, struct.unpack_from("<h", raw, 28)[0])
    elif kind == 4:
        msg = mav.command_long_encode(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL if i[2] & 1 else ml.MAV_CMD_REQUEST_MESSAGE,
                                      0, *f)
    elif kind == 5:
        msg = mav.timesync_encode(struct.unpack_from("<q", raw, 0)[0], struct.unpack_from("<q", raw, 8)[0])
    else:
        msg = ml.MAVLink_highres_imu_message(struct.unpack_from("<Q", raw, 0)[0], *f[:6], 0, 0, 0, 0, 0, 0, 0, i[0], i[1] & 0xFF)
    return msg.pack(mav)


def fuzz_input(data: bytes) -> None:
    """One hostile input through the gateway's input paths; raises AssertionError on a
    violated invariant, anything else is a crash."""
    gw = fuzz_gateway()
    if not data:
        return
    src = gw.inputs.sources[0]
    mode = data[0] % 4
    body = data[1:]
    before = dict(src.decoder_counters)
    if mode == 0:  # raw bytes as one datagram on the IMU link
        src.ingest("fuzz", body, True)
    elif mode == 1:  # raw bytes as a stream cut at a point the data chooses, on a GCS link
        cut = body[0] % (len(body) + 1) if body else 0
        gw.ingest_gcs(0, "fuzz-stream", body[:cut], False)
        gw.ingest_gcs(0, "fuzz-stream", body[cut:], False)
    else:  # valid frames with hostile fields, optionally with a byte flipped
        body = body or b"\x00"
        frame = bytearray(_structured(gw, body))
        if mode == 3 and len(body) > 3:
            frame[body[1] % len(frame)] ^= body[2] or 1
        if body[0] % 7 == 6:  # HIGHRES_IMU: the IMU link
            src.ingest("fuzz", bytes(frame), True)
        else:
            gw.ingest_gcs(0, "fuzz", bytes(frame), True)
    batch = src.imu.take_batch()
    if batch is not None:
        gw._fed(gw.inputs.on_batches(0, [batch]))
        gw.flush_input()
    c = src.decoder_counters
    assert gw.vehicle.counters["handler_errors"] == 0, "a message handler raised (see STATUSTEXT)"
    assert gw.core_errors == 0, "the aligner raised on input"
    assert c["accepted"] <= c["frames"], c
    assert all(c[k] >= before[k] for k in before), (before, c)
    # the decoder is never left stuck: a good frame in the next datagram is always decoded
    n = c["accepted"]
    src.ingest("fuzz", _GOOD_FRAME(gw), True)
    assert c["accepted"] == n + 1, "parser did not recover"
    src.imu.take_batch()


def _GOOD_FRAME(gw):
    return gw.packer.pack(gw.ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))


def _fuzz_worker(n: int, seed: int, out_q) -> None:
    from hypothesis import HealthCheck, Phase, given, seed as hseed, settings, strategies as st

    count = [0]

    @hseed(seed)
    @settings(max_examples=n, phases=[Phase.generate, Phase.shrink], database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(st.binary(min_size=1, max_size=600))
    def target(data):
        count[0] += 1
        fuzz_input(data)

    t0 = time.perf_counter()
    err = None
    try:
        target()
    except Exception as e:  # report the falsifying input's failure
        err = f"{type(e).__name__}: {e}"
    out_q.put({"inputs": count[0], "seconds": time.perf_counter() - t0, "error": err})


def atheris_main() -> None:
    """Entry of one atheris worker process (libFuzzer options on the command line)."""
    import atheris

    from ...align import aligner  # noqa: F401  (numpy, scipy and the core: imported uninstrumented)
    from ... import config  # noqa: F401

    with atheris.instrument_imports():
        # instrumented for coverage feedback: the modules every input goes through
        from ...gateway import loop  # noqa: F401
        from ...gateway.mavlink import codec, params, signing, source, vehicle  # noqa: F401
    fuzz_gateway()
    atheris.Setup(sys.argv, fuzz_input)
    atheris.Fuzz()


def _have_atheris() -> bool:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return False
    return True


def bench_fuzz_atheris(n: int, workers: int, workdir: Path) -> dict:
    per = -(-n // workers)
    procs = []
    t0 = time.perf_counter()
    for w in range(workers):
        art = workdir / f"fuzz{w}"
        art.mkdir(exist_ok=True)
        cmd = [sys.executable, "-c", "from rocketalign.tools.bench.fuzz import atheris_main; atheris_main()",
               f"-runs={per}", f"-seed={1000 + w}", "-max_len=600", f"-artifact_prefix={art}/", "-print_final_stats=1"]
        log = open(art / "fuzz.log", "w")  # a file, not a pipe: libFuzzer's chatter must never block it
        procs.append((subprocess.Popen(cmd, cwd=art, stdout=subprocess.DEVNULL, stderr=log), log, art))
    total, errors = 0, []
    for p, log, art in procs:
        p.wait()
        log.close()
        err = (art / "fuzz.log").read_text(errors="replace")
        runs = [int(ln.split(":")[-1]) for ln in err.splitlines() if ln.startswith("stat::number_of_executed_units")]
        total += runs[-1] if runs else 0
        if p.returncode != 0:
            errors.append(err[-1500:])
    wall = time.perf_counter() - t0
    return {"engine": "atheris (libFuzzer, coverage-guided)", "inputs": total, "workers": workers, "wall_s": wall,
            "inputs_per_s": total / wall, "errors": errors}


def bench_fuzz(n: int, workers: int, engine: str = "hypothesis", workdir: Path = None) -> dict:
    if n <= 0:
        return {"skipped": "--fuzz 0"}
    if engine == "auto":
        engine = "atheris" if _have_atheris() else "hypothesis"
    if engine == "atheris":
        with tempfile.TemporaryDirectory(prefix="rocketalign-fuzz-") as tmp:
            return bench_fuzz_atheris(n, workers, Path(workdir or tmp))
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    per = -(-n // workers)
    procs = [ctx.Process(target=_fuzz_worker, args=(per, 1000 + w, q)) for w in range(workers)]
    t0 = time.perf_counter()
    for p in procs:
        p.start()
    res = [q.get() for _ in procs]
    for p in procs:
        p.join(10)
    wall = time.perf_counter() - t0
    total = sum(r["inputs"] for r in res)
    return {"engine": "hypothesis", "inputs": total, "workers": workers, "wall_s": wall,
            "inputs_per_s": total / wall, "errors": [r["error"] for r in res if r["error"]]}
