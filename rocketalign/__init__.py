"""rocketalign: swaying-base initial alignment of a rocket's strapdown IMU.

The numerical core lives in :mod:`rocketalign.align`, the simulator in :mod:`rocketalign.sim`,
every wire in :mod:`rocketalign.gateway`, the command line in :mod:`rocketalign.tools`.
"""

__version__ = "0.1.0"
