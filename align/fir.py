"""Kaiser-window FIR low-pass prefilter (paper section 3, eq. (10)-(14)).

The paper designs a linear-phase FIR by windowing the ideal low-pass impulse response
h_d(n) (13) with a Kaiser window (10), whose Bessel function I0 is (11), and sizes it with
the rough rule (12). We design the same filter with scipy.signal: ``kaiserord`` gives
Kaiser's empirical length and beta for a stop-band attenuation and transition width (the
precise form of (12)), ``firwin`` windows the ideal response (13)-(14). The length is made
odd so the filter is type I with an integer group delay of (N-1)/2 samples, and the
attenuation is verified on the designed taps and the length grown until it is met.

Group delay: a linear-phase FIR delays every frequency by the same (N-1)/2 samples; the
aligner compensates it by pairing output sample k with input time k - (N-1)/2.

Where and at what rate the aligner filters, by measurement (``rocketalign experiment``, paper
scenario, 8 runs): the specific force is projected into the i_b0 frame first and filtered
there. In i_b0 axes gravity is almost constant (it turns at the earth rate) and the lever-arm
acceleration is the second derivative of a bounded periodic term, so a low-pass leaves gravity
and removes the sway. Filtered in body axes instead, the sway-modulated gravity components are
smeared and the attitude error grows to ~12" tilt and ~20' heading at 900 s (against 2" and the
heading floor in i_b0). The filter runs on 0.1 s velocity increments (10 Hz): at the IMU's
100 Hz the result is the same to 0.01" and the run takes 3.7x as long.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class FirDesign:
    taps: np.ndarray
    fs_hz: float
    f_pass_hz: float
    f_stop_hz: float
    atten_db: float  # requested
    beta: float

    @property
    def numtaps(self) -> int:
        return int(self.taps.size)

    @property
    def delay_samples(self) -> int:
        return (self.taps.size - 1) // 2

    @property
    def delay_s(self) -> float:
        return self.delay_samples / self.fs_hz

    def response_db(self, f_hz):
        """Magnitude response [dB] at frequencies f_hz."""
        _, h = signal.freqz(self.taps, worN=np.atleast_1d(np.asarray(f_hz, dtype=float)), fs=self.fs_hz)
        return 20.0 * np.log10(np.maximum(np.abs(h), 1e-300))

    def stopband_atten_db(self, n: int = 4096) -> float:
        """Worst attenuation [dB, positive] from f_stop to Nyquist."""
        f = np.linspace(self.f_stop_hz, self.fs_hz / 2.0, n)
        return float(-np.max(self.response_db(f)))


def design_kaiser_lowpass(fs_hz: float, f_pass_hz: float, f_stop_hz: float, atten_db: float = 60.0) -> FirDesign:
    """Linear-phase Kaiser-window low-pass: unity DC gain, at least ``atten_db`` from
    ``f_stop_hz`` to Nyquist (the taps grow until the designed filter meets it).

    Parameters
    ----------
    fs_hz : sample rate of the filtered stream [Hz].
    f_pass_hz, f_stop_hz : edges of the transition band [Hz], 0 < f_pass < f_stop < fs/2.
    atten_db : stop-band attenuation [dB], >= 21.

    Returns
    -------
    FirDesign with an odd number of taps (type I, integer delay ``(numtaps - 1) / 2``).

    References
    ----------
    The paper, eq. (10)-(14) (Kaiser window, beta and order from the attenuation and the
    transition width); scipy.signal.kaiserord and firwin, which implement them.

    Notes
    -----
    The design costs ~40 ms (the attenuation check) and every aligner, and its recomputation,
    asks for the same one: designs are cached on the (float) arguments and shared, so their
    taps are read-only.
    """
    return _design_cached(float(fs_hz), float(f_pass_hz), float(f_stop_hz), float(atten_db))


@functools.lru_cache(maxsize=32)
def _design_cached(fs_hz: float, f_pass_hz: float, f_stop_hz: float, atten_db: float) -> FirDesign:
    nyq = fs_hz / 2.0
    if not (0.0 < f_pass_hz < f_stop_hz < nyq):
        raise ValueError(f"need 0 < f_pass ({f_pass_hz}) < f_stop ({f_stop_hz}) < fs/2 ({nyq}) [Hz]")
    if atten_db < 21.0:
        raise ValueError("atten_db below 21 dB is no better than a rectangular window")
    numtaps, beta = signal.kaiserord(atten_db, (f_stop_hz - f_pass_hz) / nyq)
    numtaps |= 1  # odd: type I, integer delay
    cutoff = 0.5 * (f_pass_hz + f_stop_hz)
    for _ in range(64):
        taps = signal.firwin(numtaps, cutoff, window=("kaiser", beta), fs=fs_hz)
        d = FirDesign(taps, fs_hz, f_pass_hz, f_stop_hz, atten_db, beta)
        if d.stopband_atten_db() >= atten_db:
            taps.flags.writeable = False  # shared by every caller of the cache
            return d
        numtaps += 2
    raise RuntimeError("Kaiser design did not reach the requested attenuation")  # pragma: no cover


design_kaiser_lowpass.cache_clear = _design_cached.cache_clear  # for benchmarks timing the design itself


class StreamingFir:
    """Causal FIR over the rows of (n, channels) blocks, with its state between blocks.

    Feeding a signal in blocks of any size gives the same output as one call (to rounding).
    """

    def __init__(self, design: FirDesign, channels: int = 3):
        self.design = design
        self.channels = channels
        self._zi = np.zeros((design.numtaps - 1, channels))
        self.n_in = 0

    def __call__(self, x):
        x = np.asarray(x, dtype=float).reshape(-1, self.channels)
        if x.shape[0] == 0:
            return x.copy()
        if x.shape[0] == 1:
            # one row (a streaming edge): what lfilter's FIR path computes for it, the taps
            # times the sample (np.convolve of a one-sample signal) plus the state, without
            # its ~50 µs of argument handling; the same numbers bit for bit
            full = self.design.taps[:, None] * x
            full[:-1] += self._zi
            self._zi = full[1:]
            self.n_in += 1
            return full[:1]
        y, self._zi = signal.lfilter(self.design.taps, [1.0], x, axis=0, zi=self._zi)
        self.n_in += x.shape[0]
        return y

    @property
    def warm(self) -> bool:
        """True once a full window of input has been seen (outputs are no longer transients)."""
        return self.n_in >= self.design.numtaps
