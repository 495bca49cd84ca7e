"""Where the surrounding vehicles' accelerations come from.

The paper's traffic is scripted: every surrounding vehicle keeps its lane (no
lateral acceleration) and its speed, except scenario 4's leaders, which follow one
shared acceleration profile. This is the seam for reactive neighbours (IDM) or
another backend: any callable ``(state, profile) -> accel`` returning the requested
accelerations **component-major**, shape [2, N, E] ((a_x, a_y), vehicle, environment;
see state.py), can replace ``ScriptedTraffic``. The simulation overwrites the ego's
row (vehicle 0) with its action, so the callable may return a buffer it reuses.
"""

from __future__ import annotations

import numpy as np

from hybridlane.sim.scenarios import AccelerationProfile, Scenario
from hybridlane.sim.state import TrafficState


class ScriptedTraffic:
    """Constant speed in lane, plus the shared profile on the scenario's profiled vehicles."""

    def __init__(self, scenario: Scenario):
        self._profiled = np.flatnonzero(np.asarray(scenario.profiled))
        self._zeros: np.ndarray | None = None

    def __call__(self, state: TrafficState, profile: AccelerationProfile) -> np.ndarray:
        shape = state.data.shape[1:]
        if self._zeros is None or self._zeros.shape[1:] != shape:
            self._zeros = np.zeros((2,) + shape)
        accel = self._zeros  # only the ego's row (overwritten by the simulation) and the profiled rows change
        if self._profiled.size:
            accel[1, self._profiled] = profile(state.t)
        return accel
