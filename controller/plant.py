"""The Cosserat twin as the simulated plant: a simulated tracker that measures the wrist's true tip.

With `wristctl run --plant twin`, the tip the controller publishes as `measured_cp` (with
`"source": "tracker"`) comes from the twin at the wires' true positions behind the simulated
drives (backlash included), with optional Gaussian tracker noise, while the controller's own
model estimate stays in the same message as `model_position`, `model_direction`, `model_theta`
and `model_phi`. Scenario reports then show the model's real error.
"""

from __future__ import annotations

import logging
import math
import random

import numpy as np

from wristctl.kinematics import Pose
from wristctl.kinematics.twin import Twin, TwinSolveError

log = logging.getLogger(__name__)


class TwinTracker:
    """Measures the twin's tip at given wire positions (mm), like an electromagnetic tracker would.

    Parameters
    ----------
    twin : Twin
    noise_mm : float
        Standard deviation of the position noise per axis (mm).
    noise_deg : float
        Standard deviation of the direction noise (deg).
    seed : int
    """

    def __init__(self, twin: Twin, noise_mm: float = 0.0, noise_deg: float = 0.0, seed: int = 0) -> None:
        self.twin = twin
        self.noise_mm = noise_mm
        self.noise_rad = math.radians(noise_deg)
        self._rng = random.Random(seed)
        self.failures = 0

    def measure(self, q: tuple[float, float]) -> Pose | None:
        """The tracker's pose at wire positions q, or None when the twin cannot be solved there."""
        lim = self.twin.dl_max
        qc = [max(-lim[i], min(lim[i], q[i])) for i in range(2)]
        try:
            pose = self.twin.solve(qc).pose
        except TwinSolveError as e:
            self.failures += 1
            log.warning("tracker: %s", e)
            return None
        if self.noise_mm == 0.0 and self.noise_rad == 0.0:
            return pose
        g = self._rng.gauss
        pos = pose.position + np.array([g(0, self.noise_mm) for _ in range(3)])
        theta = max(0.0, pose.theta + g(0, self.noise_rad))
        phi = pose.phi + (g(0, self.noise_rad) / max(math.sin(pose.theta), 1e-3) if pose.theta > 1e-6 else 0.0)
        return Pose(pos, _rotation(theta, phi), theta, phi)


def _rotation(theta: float, phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]])
    return rz @ ry @ rz.T
