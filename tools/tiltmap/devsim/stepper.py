"""devsim's own physics of one PTU-46 axis: a stepper controller stepped at a fixed tick.

This is the simulator's model of the real controller, written independently of the driver's
closed-form description of a move (services/ptu_driver/profile.py) so that the driver's and
sync's model of a move is judged by something other than itself.  Nothing here plans a move:
at every instant the controller decides what to do from the axis' *current* state (position p,
signed speed u) and the set-point in force (target X, desired speed v, base speed vb,
acceleration a), the way a stepper ramp generator does:

- at rest away from the target it starts at once at min(v, vb): nothing below the base speed is
  ramped, in either direction;
- it accelerates at a towards v, and slows down at a towards v when v was lowered (to vb, then
  at once to v, when v is below the base speed);
- it brakes at a when the distance it needs to get down to vb, (u² − vb²)/2a, reaches the
  distance left, and stops at the target at vb (an instant stop from vb);
- it never brakes harder than a: given a target closer than its braking distance, it brakes,
  passes the target, stops at vb and comes back;
- moving away from its target (a new target behind it), it brakes at a to vb, stops, and
  starts towards the target at min(v, vb);
- a halt brakes at a to vb and stops where that leaves it.

Units are the caller's (steps and seconds in the emulator, degrees in direct mode).

Time-stepping: the state is advanced tick by tick (`tick_s`, 0.5 ms by default, the update period
of the controller), and the controller re-decides from the state at every tick, so no decision
outlives a tick.  Within a tick the motion is integrated in closed form (constant acceleration),
and the instants inside the tick at which the decision changes (v reached, braking point,
base speed reached, target reached) are solved for and the tick is split there, as a ramp
generator switches at the step where it must, not at the end of its update period.  A command
takes effect at its own instant (split likewise).  Every piece of the trajectory is kept, so the
position at any instant, past or (integrated lazily) future, is exact for the model.
"""
from __future__ import annotations

import bisect
import functools
import math
import threading

import numpy as np

DEFAULT_TICK_S = 0.0005


def locked(method):
    """The emulator's threads share an axis (the PTU's commands, the laser's queries): every
    public method holds the axis' lock, since a query integrates ahead and a command cuts."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)
    return wrapper


class StepperAxis:
    """One axis.  The trajectory is a list of pieces (t, p, u, acc): from t (until the next
    piece) the position is p + u·τ + acc·τ²/2.  Pieces are at most one tick long while the axis
    moves; at rest the last piece lasts until the next command."""

    MAX_EVENTS_PER_TICK = 64

    def __init__(self, t0: float = 0.0, position: float = 0.0, speed: float = 1.0,
                 base: float = 0.0, accel: float = 1.0, tick_s: float = DEFAULT_TICK_S,
                 keep_s: float = 10.0):
        if not tick_s > 0:
            raise ValueError(f"tick_s must be > 0, got {tick_s}")
        self._lock = threading.RLock()
        self.tick = float(tick_s)
        # Trajectory kept this long behind the frontier: the laser asks for the tilt at instants of
        # the frame it is sending (well under a second back).  At 0.5 ms pieces a moving axis adds
        # ~2000 a second: 120 s of them held ~30 MB, which the soak saw as devsim's memory growing.
        self.keep_s = float(keep_s)
        self.target = float(position)
        self.v, self.vb, self.a = float(speed), float(base), float(accel)
        self._check(self.v, self.vb, self.a)
        self.halting = False
        self.last_command_t = float(t0)
        self._T = [float(t0)]
        self._P = [float(position)]
        self._U = [0.0]
        self._A = [0.0]
        # numpy copies of the pieces for vectorised queries, filled up to _arr_n on demand
        self._buf = np.zeros((4, 0))
        self._arr_n = 0
        # the integration frontier: (time, position, speed); resting means the last piece is
        # a rest that lasts until the next command
        self._ft, self._fp, self._fu = float(t0), float(position), 0.0
        self.resting = True
        self.rest_t = float(t0)                # start of the rest (valid when resting)

    # ------------------------------------------------------------------ commands
    @staticmethod
    def _check(v, vb, a):
        if not (v > 0 and vb >= 0 and a > 0 and math.isfinite(v + vb + a)):
            raise ValueError(f"need v > 0, vb >= 0, a > 0 (v={v}, vb={vb}, a={a})")

    @locked
    def command(self, t: float, target: float | None = None, speed: float | None = None,
                base: float | None = None, accel: float | None = None) -> None:
        """A new set-point from instant t on (any of target, desired speed, base speed,
        acceleration); the controller carries on from the state the axis has at t."""
        v = self.v if speed is None else float(speed)
        vb = self.vb if base is None else float(base)
        a = self.a if accel is None else float(accel)
        self._check(v, vb, a)
        self._cut(t)
        self.v, self.vb, self.a = v, vb, a
        if target is not None:
            self.target = float(target)
        self.halting = False
        self._wake(t)

    @locked
    def halt(self, t: float) -> float:
        """Brake at a to the base speed from instant t and stop there; returns where it stops."""
        self._cut(t)
        p, u = self._fp, self._fu
        w = abs(u)
        stop = p + math.copysign((w * w - self.vb * self.vb) / (2 * self.a), u) if w > self.vb else p
        self.target = stop
        self.halting = True
        self._wake(t)
        return stop

    @locked
    def place(self, t: float, position: float) -> None:
        """At rest at `position` from t on (a reset calibration's end)."""
        self._cut(t)
        self.target = float(position)
        self.halting = False
        self._fp, self._fu = float(position), 0.0
        self._rest(t, float(position))

    # ------------------------------------------------------------------ queries
    @locked
    def state(self, t: float) -> tuple[float, float]:
        """(position, signed speed) at instant t (the start state before the first kept piece)."""
        t = float(t)
        self._advance(t)
        k = bisect.bisect_right(self._T, t) - 1
        if k < 0:
            return self._P[0], 0.0
        tau = t - self._T[k]
        return (self._P[k] + self._U[k] * tau + 0.5 * self._A[k] * tau * tau,
                self._U[k] + self._A[k] * tau)

    def position(self, t: float) -> float:
        return self.state(t)[0]

    def velocity(self, t: float) -> float:
        return self.state(t)[1]

    @locked
    def acceleration(self, t: float) -> float:
        """The acceleration the controller applies just after instant t."""
        self._advance(float(t))
        k = bisect.bisect_right(self._T, float(t)) - 1
        return self._A[k] if k >= 0 else 0.0

    @locked
    def positions(self, times) -> np.ndarray:
        """Vectorised position at many instants (the laser's readings)."""
        times = np.asarray(times, dtype=float)
        if times.size == 0:
            return np.empty(times.shape)
        self._advance(float(times.max()))
        T, P, U, A = self._piece_arrays()
        k = np.searchsorted(T, times, side="right") - 1
        before = k < 0
        k = np.maximum(k, 0)
        tau = times - T[k]
        out = P[k] + U[k] * tau + 0.5 * A[k] * tau * tau
        return np.where(before, P[0], out)

    @locked
    def moving(self, t: float) -> bool:
        """Whether the axis moves at instant t (a piece with speed or acceleration)."""
        t = float(t)
        self._advance(t)
        k = bisect.bisect_right(self._T, t) - 1
        return k >= 0 and (self._U[k] != 0.0 or self._A[k] != 0.0)

    @locked
    def rest_time(self, horizon: float = math.inf) -> float | None:
        """When the axis comes to rest with no further command, if that is before `horizon`
        (the model is integrated up to there); None if it is still moving then."""
        self._advance(horizon)
        return self.rest_t if self.resting else None

    @locked
    def pieces(self, t_from: float = -math.inf, t_to: float = math.inf):
        """The kept trajectory pieces (t, p, u, acc) that start in [t_from, t_to)."""
        if math.isfinite(t_to):
            self._advance(t_to)
        lo = bisect.bisect_left(self._T, t_from)
        hi = bisect.bisect_left(self._T, t_to)
        return list(zip(self._T[lo:hi], self._P[lo:hi], self._U[lo:hi], self._A[lo:hi]))

    # ------------------------------------------------------------------ the trajectory
    def _piece_arrays(self):
        """(T, P, U, A) as arrays; only pieces added since the last call are copied."""
        n = len(self._T)
        if self._arr_n < n:
            if self._buf.shape[1] < n:
                grown = np.zeros((4, max(2 * self._buf.shape[1], n, 1024)))
                grown[:, :self._arr_n] = self._buf[:, :self._arr_n]
                self._buf = grown
            k = self._arr_n
            for row, src in enumerate((self._T, self._P, self._U, self._A)):
                self._buf[row, k:n] = src[k:n]
            self._arr_n = n
        return self._buf[0, :n], self._buf[1, :n], self._buf[2, :n], self._buf[3, :n]

    def _append(self, t, p, u, acc) -> None:
        self._T.append(t)
        self._P.append(p)
        self._U.append(u)
        self._A.append(acc)

    def _cut(self, t: float) -> None:
        """Make t the frontier: integrate up to it, drop what was integrated beyond it (that was
        the future without this command) and take the state at t."""
        t = float(t)
        if t < self.last_command_t:
            raise ValueError(f"commands must come in time order ({t} < {self.last_command_t})")
        self.last_command_t = t
        self._advance(t)
        p, u = self.state(t)
        k = bisect.bisect_left(self._T, t)
        del self._T[k:], self._P[k:], self._U[k:], self._A[k:]
        self._arr_n = min(self._arr_n, k)
        self._ft, self._fp, self._fu = t, p, u
        self.resting = False
        self._prune(t)

    def _wake(self, t: float) -> None:
        # the state at t starts a piece (the controller decides at once what it does)
        self._ft = t
        self._integrate_tick(self._next_tick(t))

    def _rest(self, t: float, p: float) -> None:
        self._append(t, p, 0.0, 0.0)
        self._ft, self._fp, self._fu = t, p, 0.0
        self.resting = True
        self.rest_t = t

    def _prune(self, t: float) -> None:
        if len(self._T) > 4096 and self._T[0] < t - self.keep_s:
            k = bisect.bisect_left(self._T, t - self.keep_s) - 1
            if k > 0:
                del self._T[:k], self._P[:k], self._U[:k], self._A[:k]
                self._arr_n = 0

    def _next_tick(self, t: float) -> float:
        """The first tick boundary strictly after t (ticks at whole multiples of tick_s)."""
        k = math.floor(t / self.tick)
        nxt = (k + 1) * self.tick
        if nxt - t < 1e-12:
            nxt += self.tick
        return nxt

    def _advance(self, t_until: float) -> None:
        """Step the controller until the frontier passes t_until (or the axis rests)."""
        n0 = len(self._T)
        while not self.resting and self._ft <= t_until:
            self._integrate_tick(self._next_tick(self._ft))
        if len(self._T) > n0 + 4096:
            self._prune(self._ft)

    def _integrate_tick(self, t_end: float) -> None:
        """One controller tick from the frontier to t_end, split at the decision changes."""
        t, p, u = self._ft, self._fp, self._fu
        for _ in range(self.MAX_EVENTS_PER_TICK):
            if t >= t_end:
                break
            d = self._decide(p, u)
            if d is None:                                     # at rest
                self._rest(t, self.target if not self.halting else p)
                if self.halting:
                    self.target = p
                    self.halting = False
                return
            u, acc, horizon, u_after = d
            if horizon <= t_end - t:
                dur, event = horizon, True
            else:
                dur, event = t_end - t, False
            if dur > 0:
                self._append(t, p, u, acc)
                p += u * dur + 0.5 * acc * dur * dur
                u += acc * dur
                t = t + dur if event else t_end
            if event:
                u = u_after                                   # exactly the speed switched to
        else:
            raise RuntimeError(f"stepper: no progress within a tick at t={t} (p={p}, u={u}, "
                               f"target={self.target}, v={self.v}, vb={self.vb}, a={self.a})")
        self._ft, self._fp, self._fu = t, p, u

    def _decide(self, p: float, u: float):
        """The controller's decision in state (p, u): None when it stops here for good, else
        (speed now (instant changes at or below the base speed applied), acceleration, how
        long that lasts at most before the decision changes, speed at that instant)."""
        v, vb, a, X = self.v, self.vb, self.a, self.target
        eps_u = 1e-9 * (1.0 + v + vb)
        eps_p = 1e-9 * (1.0 + abs(X))
        if self.halting:
            w = abs(u)
            if w <= vb + eps_u:
                return None
            sg = 1.0 if u > 0 else -1.0
            return u, -sg * a, (w - vb) / a, sg * vb
        d = X - p
        if abs(d) <= eps_p and abs(u) <= vb + eps_u:
            return None                                       # at the target, slow enough to stop
        s = (1.0 if d > 0 else -1.0) if abs(d) > eps_p else (1.0 if u > 0 else -1.0)
        D = max(s * d, 0.0)                                   # distance left
        us = s * u                                            # speed towards the target
        if us < 0:                                            # going away from it
            w = -us
            if w > vb + eps_u:
                return u, s * a, (w - vb) / a, -s * vb        # brake to the base speed first
            us = 0.0                                          # then stop at once
        if v <= vb:
            if us > vb + eps_u:
                return s * us, -s * a, (us - vb) / a, s * vb  # down to the base speed at a ...
            return s * v, 0.0, D / v, s * v                   # ... and at v (instant) to the target
        us = max(us, vb)                                      # no ramp below the base speed
        db = (us * us - vb * vb) / (2 * a)                    # distance to brake to vb
        if us > vb + eps_u and db >= D - eps_p:
            return s * us, -s * a, (us - vb) / a, s * vb      # braking
        if us < v - eps_u:
            # accelerate until v, or until the braking distance meets the distance left
            peak = math.sqrt((2 * a * D + us * us + vb * vb) / 2)
            top = min(v, peak)
            return s * us, s * a, max(top - us, 0.0) / a, s * top
        if us > v + eps_u:
            return s * us, -s * a, (us - v) / a, s * v        # slow down to a lowered v
        return s * v, 0.0, max(D - (v * v - vb * vb) / (2 * a), 0.0) / v, s * v   # cruise
