"""Jerk-limited 250 Hz joint references for one arm, and the safe stop (ROS-free).

Each tick :meth:`ArmStreamer.step` writes the next reference into the preallocated arrays
``q_ref_rad`` / ``dq_ref_rad_s``:

* HOLD: the reference stays where it is (the robot holds still);
* TRACK: the next sample of a :class:`~tube_exec.trajectory.TimedTrajectory` (TOPP-RA's
  time-optimal timing, smoothed so that velocity, acceleration and jerk stay within the arm's
  limits); ruckig's input state follows the reference every tick, so that a stop can start
  from the exact kinematic state at any moment; at the last sample it goes back to HOLD;
* STOP: the safe stop, one preallocated ruckig instance per arm on its velocity interface to
  zero velocity and acceleration within the velocity, acceleration and jerk limits (the pattern
  of ruckig's ``06_stop`` example); at rest it goes back to HOLD.

Why ruckig does not chase the trajectory sample by sample: measured on random paths, ruckig
aiming at a moving target state 1 to 10 ticks ahead lags behind whenever the reference runs at
its acceleration limit, by up to 0.4 rad, and stretches the motion by up to 70 %
(docs/executive.md). Streaming the pre-smoothed samples is exact and as fast as TOPP-RA's
optimum plus the smoothing window.

Per tick nothing here logs, blocks or creates buffers (the reference arrays and ruckig's input
and output are preallocated; numpy and the binding make small temporaries); a ruckig error
during a stop becomes an immediate hold and is counted.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization

from tube_common.errors import StateError
from tube_exec.limits import ArmLimits
from tube_exec.trajectory import TimedTrajectory

__all__ = ["StreamMode", "ArmStreamer"]


class StreamMode(IntEnum):
    """What the streamer is doing."""

    HOLD = 0
    TRACK = 1
    STOP = 2


_ZERO7 = [0.0] * 7


class ArmStreamer:
    """Jerk-limited reference generator for one 7-joint arm.

    Args:
        limits: velocity, acceleration and jerk limits used by ruckig.
        dt_s: control period [s] (0.004 for EGM at 250 Hz).

    Attributes:
        q_ref_rad: (7,) the reference of the current tick [rad] (read it, do not keep it).
        dq_ref_rad_s: (7,) its velocity [rad/s].
        mode: the current :class:`StreamMode`.
        progress: index of the trajectory sample reached.
        ruckig_errors: how many ruckig updates failed during a stop (each gives a hold).
        last_result: ruckig's last :class:`ruckig.Result`.
    """

    def __init__(self, limits: ArmLimits, dt_s: float = 0.004) -> None:
        self.dt_s = float(dt_s)
        self._otg = Ruckig(7, self.dt_s)
        self._inp = InputParameter(7)
        self._out = OutputParameter(7)
        self._inp.max_velocity = list(limits.velocity_rad_s)
        self._inp.max_acceleration = list(limits.acceleration_rad_s2)
        self._inp.max_jerk = list(limits.jerk_rad_s3)
        self._amax = np.asarray(limits.acceleration_rad_s2) * 0.999
        self._vmax = np.asarray(limits.velocity_rad_s) * 0.999
        self.q_ref_rad = np.zeros(7)
        self.dq_ref_rad_s = np.zeros(7)
        self._traj: TimedTrajectory | None = None
        self._last = 0
        self.mode = StreamMode.HOLD
        self.progress = 0
        self.ruckig_errors = 0
        self.last_result = Result.Finished
        self._velocity_bound = [0.0] * 7

    # -- commands (call from the loop thread, between ticks) -------------------------------
    def reset(self, q_rad) -> None:
        """Hold at ``q_rad`` (7,) [rad] at rest: at start and after the robot stopped by itself."""
        self.q_ref_rad[:] = q_rad
        self.dq_ref_rad_s[:] = 0.0
        inp = self._inp
        inp.current_position = self.q_ref_rad.tolist()
        inp.current_velocity = _ZERO7
        inp.current_acceleration = _ZERO7
        self.mode = StreamMode.HOLD
        self._traj = None
        self.progress = 0

    def start(self, traj: TimedTrajectory) -> None:
        """Begin tracking ``traj``; the streamer must be holding (at rest).

        Raises:
            StateError: not in HOLD (moving or stopping).
        """
        if self.mode is not StreamMode.HOLD:
            raise StateError(f"cannot start a trajectory while {self.mode.name}")
        self._traj = traj
        self._last = traj.n_samples - 1
        self.progress = 0
        self.mode = StreamMode.TRACK

    def stop(self) -> None:
        """Safe stop: decelerate to rest within the limits (no-op when already holding)."""
        if self.mode is StreamMode.HOLD:
            return
        inp = self._inp
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.No
        inp.target_velocity = _ZERO7
        inp.target_acceleration = _ZERO7
        self.mode = StreamMode.STOP
        self._traj = None

    # -- the tick ---------------------------------------------------------------------------
    def step(self) -> StreamMode:
        """Compute the reference of the next tick into ``q_ref_rad`` / ``dq_ref_rad_s``.

        Returns:
            The mode after this tick (TRACK -> HOLD when the trajectory is done,
            STOP -> HOLD at rest).
        """
        mode = self.mode
        if mode is StreamMode.HOLD:
            return mode
        inp, out = self._inp, self._out
        if mode is StreamMode.TRACK:
            traj = self._traj
            k = self.progress + 1
            if k >= self._last:
                k = self._last
            self.progress = k
            self.q_ref_rad[:] = traj.q_rad[k]
            self.dq_ref_rad_s[:] = traj.dq_rad_s[k]
            inp.current_position = traj.q_rad[k]
            inp.current_velocity = traj.dq_rad_s[k]
            inp.current_acceleration = np.clip(traj.ddq_rad_s2[k], -self._amax, self._amax)
            if k == self._last:
                self.dq_ref_rad_s[:] = 0.0
                inp.current_velocity = _ZERO7
                inp.current_acceleration = _ZERO7
                self.mode = StreamMode.HOLD
                self._traj = None
            return self.mode
        try:
            res = self._otg.update(inp, out)
        except Exception:  # ruckig raises RuckigError on an infeasible input
            res = Result.Error
        self.last_result = res
        if res != Result.Working and res != Result.Finished:
            # a failing stop: hold where we are, at rest
            self.ruckig_errors += 1
            self.dq_ref_rad_s[:] = 0.0
            inp.current_velocity = _ZERO7
            inp.current_acceleration = _ZERO7
            self.mode = StreamMode.HOLD
            return self.mode
        self.q_ref_rad[:] = out.new_position
        self.dq_ref_rad_s[:] = out.new_velocity
        out.pass_to_input(inp)
        if res == Result.Finished:  # at rest
            self.dq_ref_rad_s[:] = 0.0
            inp.current_velocity = _ZERO7
            inp.current_acceleration = _ZERO7
            self.mode = StreamMode.HOLD
        return self.mode
