"""The state of every vehicle of every environment, as rows of NumPy arrays."""

from __future__ import annotations

import numpy as np

X, Y, VX, VY, AX, AY = range(6)  # rows of TrafficState.data (and columns of ``kinematics``)


class TrafficState:
    """Positions, speeds and the last applied accelerations of [E, N] vehicles.

    Stored component-major, as one C-contiguous array ``data`` [6, N, E] holding
    (x, y, vx, vy, ax, ay): every quantity of every vehicle is a contiguous row over
    the environments, so that the step's operations run on long contiguous rows and
    reductions over vehicles run along a leading axis (the fast direction in NumPy).

    The public views keep the [E, N] shape: ``x``, ``y``, ``vx``, ``vy``, ``ax``, ``ay``
    are writable views [E, N] (``data[i].T``), ``kinematics`` a view [E, N, 4] of
    (x, y, vx, vy) and ``accel`` a view [E, N, 2] of (ax, ay). Vehicle 0 is the ego.
    ``x``/``vx``/``ax`` are lateral (m, m/s, m/s^2), ``y``/``vy``/``ay`` longitudinal.
    ``t`` is the time of each environment (s, [E]).
    """

    __slots__ = ("data", "t")

    def __init__(self, x, y, vx, vy, ax=None, ay=None, t=None):
        x = np.asarray(x, float)
        e, n = x.shape
        self.data = np.zeros((6, n, e))
        for row, value in ((X, x), (Y, y), (VX, vx), (VY, vy), (AX, ax), (AY, ay)):
            if value is not None:
                self.data[row] = np.asarray(value, float).T
        self.t = np.zeros(e) if t is None else np.asarray(t, float).copy()

    x = property(lambda self: self.data[X].T)
    y = property(lambda self: self.data[Y].T)
    vx = property(lambda self: self.data[VX].T)
    vy = property(lambda self: self.data[VY].T)
    ax = property(lambda self: self.data[AX].T)
    ay = property(lambda self: self.data[AY].T)

    @property
    def kinematics(self) -> np.ndarray:
        """(x, y, vx, vy) as a view [E, N, 4]."""
        return self.data[:4].transpose(2, 1, 0)

    @kinematics.setter
    def kinematics(self, value) -> None:
        self.data[:4] = np.asarray(value, float).transpose(2, 1, 0)

    @property
    def accel(self) -> np.ndarray:
        """(ax, ay) as a view [E, N, 2]."""
        return self.data[4:].transpose(2, 1, 0)

    @accel.setter
    def accel(self, value) -> None:
        self.data[4:] = np.asarray(value, float).transpose(2, 1, 0)

    @property
    def num_envs(self) -> int:
        return self.data.shape[2]

    @property
    def num_vehicles(self) -> int:
        return self.data.shape[1]

    def copy(self) -> TrafficState:
        new = TrafficState.__new__(TrafficState)
        new.data, new.t = self.data.copy(), self.t.copy()
        return new

    def set_rows(self, rows: np.ndarray, other: TrafficState) -> None:
        """Overwrite environments ``rows`` with ``other``'s environments, in order."""
        self.data[:, :, rows] = other.data
        self.t[rows] = other.t

    def assign(self, other: TrafficState, mask: np.ndarray) -> None:
        """Overwrite the environments where ``mask`` [E] is true with ``other``'s rows."""
        np.copyto(self.data, other.data, where=mask)
        np.copyto(self.t, other.t, where=mask)
