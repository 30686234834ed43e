"""The one thing pyproject.toml cannot declare: the C extensions of the hot path
(gateway/mavlink/_highres_imu.c: plain HIGHRES_IMU frames into rows, our payloads into frames;
_datagrams.c: every waiting UDP datagram in one call, the loop shared through _recv_batch.h; align/_carry_sums.c: the carry's
per-sample checks, coning sums and per-output products; align/_frames.c: the attitude output's
frame conversion).
They need a C compiler and Python's headers at install time."""

from setuptools import Extension, setup

FLAGS = ["-O2", "-std=c11", "-D_DEFAULT_SOURCE", "-Wall", "-Wextra", "-Wno-unused-parameter",
         "-Wno-missing-field-initializers"]

setup(
    ext_modules=[
        # (_recv_batch.h: the UDP reading loop both share)
        Extension(f"rocketalign.gateway.mavlink.{name}", [f"gateway/mavlink/{name}.c"], extra_compile_args=FLAGS,
                  depends=["gateway/mavlink/_recv_batch.h"])
        for name in ("_highres_imu", "_datagrams")
    ] + [
        # no fused multiply-add: the sums are those of the Python formulas to the bit
        Extension("rocketalign.align._carry_sums", ["align/_carry_sums.c"], extra_compile_args=FLAGS + ["-ffp-contract=off"]),
        Extension("rocketalign.align._frames", ["align/_frames.c"], extra_compile_args=FLAGS + ["-ffp-contract=off"]),
    ],
)
