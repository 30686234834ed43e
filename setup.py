"""The one thing pyproject.toml cannot declare: the C extension of the HIGHRES_IMU fast path
(gateway/mavlink/_highres_imu.c). It needs a C compiler and Python's headers at install time."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "rocketalign.gateway.mavlink._highres_imu",
            ["gateway/mavlink/_highres_imu.c"],
            extra_compile_args=["-O2", "-std=c11", "-Wall", "-Wextra", "-Wno-unused-parameter",
                                "-Wno-missing-field-initializers"],
        )
    ],
)
