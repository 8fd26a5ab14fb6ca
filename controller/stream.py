"""The velocity of a commanded servo stream: the feed-forward the smoother arrives with.

A stream of joint goals is differentiated over its last `window` seconds (a slope over
several samples, robust to jitter in how they are timed), clipped to the motion limits. A
gap longer than the watchdog's timeout, or samples closer than 0.1 ms, restart the estimate
at zero: the smoother then plans to rest at the goal rather than extrapolate a stale slope.
"""

from __future__ import annotations

from collections import deque

#: Span of a stream over which its velocity is estimated (s).
VELOCITY_WINDOW_S = 0.01
_MIN_SPAN_S = 1e-4


class StreamVelocity:
    """Slope of the newest samples of a stream (see the module docstring).

    Parameters
    ----------
    max_velocity : tuple of 2 float
        The motion limits the estimate is clipped to (mm/s).
    timeout : float
        The longest span (s) over which two samples still belong to one stream.
    window : float
        The span (s) the slope is taken over.
    """

    def __init__(self, max_velocity: tuple[float, float], timeout: float, window: float = VELOCITY_WINDOW_S) -> None:
        self.vmax = (float(max_velocity[0]), float(max_velocity[1]))
        self.timeout = timeout
        self.window = window
        self._hist: deque[tuple[float, tuple[float, float]]] = deque()

    def clear(self) -> None:
        """Forget the stream: the next sample starts a new one."""
        self._hist.clear()

    def update(self, t: float, q: tuple[float, float]) -> tuple[float, float]:
        """Add the goal `q` (mm) of time `t` (s) and return the stream's velocity (mm/s)."""
        hist = self._hist
        hist.append((t, q))
        while len(hist) > 2 and t - hist[0][0] > self.window:
            hist.popleft()
        if len(hist) < 2:
            return (0.0, 0.0)
        t0, q0 = hist[0]
        dt = t - t0
        if not _MIN_SPAN_S < dt <= self.timeout:
            hist.clear()
            hist.append((t, q))
            return (0.0, 0.0)
        v = [(q[i] - q0[i]) / dt for i in range(2)]
        return (max(-self.vmax[0], min(self.vmax[0], v[0])), max(-self.vmax[1], min(self.vmax[1], v[1])))
