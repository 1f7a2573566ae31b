"""The 1 kHz force model between simulation steps, and how it stays passive.

The simulation steps at 100-500 Hz; a haptic device needs a force every millisecond. After each
step the solver provides, at the tool position x0, the force f0 and torque t0 on the tool and
their derivatives with respect to the tool's translation (`local_model.LocalContactSolver`):
the tissue's response is included, K = dF/dx of the NEXT step (the contact nodes move too), so
the model renders the tissue's stiffness rather than the far stiffer contact penalty. Between
steps the device reads

    f(x) = f0 + K clamp(x - x0),     t(x) = t0 + Kt clamp(x - x0)

Safety and passivity (no energy created), in that order:
  * K is symmetrised and projected to negative semi-definite (a restoring spring): f(x) is then
    the gradient of a potential, so over any closed path of the tool within one step the model
    does no net work on the user.
  * The extrapolation is limited to |x - x0| <= max_extrapolation [m] (the distance the tool can
    plausibly travel in one step): beyond it the force saturates instead of growing without the
    simulation having seen that pose.
  * Contact only pushes: the component of f along the direction of f0 is kept >= 0 (a tool
    pulled out of the tissue feels the force fade to zero, never suction).
  * The magnitude is capped at max_force [N] (the device's limit).
  * A time-domain passivity observer/controller (Hannaford and Ryu 2002) keeps the energy the
    environment has absorbed through the device, E = -sum f . dx (zero-order hold), from going
    negative: a tool pushed in stores energy that it may get back on the way out, but when the
    model's updates between steps would return more than was put in, the controller adds exactly
    a viscous force -b v (b at most max_damping, so it is never a spike) that dissipates the
    excess over the next tick. That damping opposes the hand's motion, so on a fast exit it may
    briefly pull: it is a dissipative port force, not contact suction.
  * A non-finite model (a diverged step) is never rendered: the force ramps to zero over
    `fade_time` instead. So is a stale one: when no new model has come for `stale_time` of haptic
    time (the simulation stalled or died), the force fades to zero over `fade_time` from what it
    was, rather than holding a force the tissue may no longer exert.
  * No jumps when a new model arrives: the force crosses over from the previous model to the new
    one over `blend_time` (default: the simulation time between the two models, i.e. one step,
    at most 0.1 s), f = (1 - s) f_old(x) + s f_new(x) with s rising linearly per tick. At a held
    pose the force then changes per tick by |f0_new - f0_old| / (ticks per step) instead of all at
    once, however late or uneven the steps are. (A blend of two conservative fields can return
    energy; the passivity controller below takes it back.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HapticModel", "LocalContactModel"]


@dataclass
class LocalContactModel:
    """What one simulation step hands to the haptic loop (world frame, SI units)."""

    position: np.ndarray
    """Tool position x0 at the step [m], (3,)."""
    force: np.ndarray
    """Force on the tool f0 [N], (3,)."""
    torque: np.ndarray
    """Torque on the tool about its origin t0 [N m], (3,)."""
    stiffness: np.ndarray
    """dF/dx [N/m], (3, 3)."""
    torque_stiffness: np.ndarray
    """dT/dx [N], (3, 3)."""
    time: float = 0.0
    """Simulation time of the step [s]."""


def _restoring(K: np.ndarray) -> np.ndarray:
    """Symmetric part of K projected onto negative semi-definite matrices."""
    S = 0.5 * (K + K.T)
    w, V = np.linalg.eigh(S)
    return (V * np.minimum(w, 0.0)) @ V.T


class HapticModel:
    """Renders a force at the haptic rate from the latest LocalContactModel."""

    def __init__(self, max_force: float = 10.0, max_extrapolation: float = 0.002, fade_time: float = 0.05,
                 max_damping: float = 5.0, stale_time: float = 0.5, blend_time: float | None = None):
        """max_force [N], max_extrapolation [m], fade_time [s], max_damping [N s/m] (the largest
        damping the passivity controller may add: within what impedance devices render stably),
        stale_time [s] (haptic time without a new model after which the force fades), blend_time
        [s] (the crossover to a new model; None: the simulation time between models, <= 0.1 s;
        0: none)."""
        self.max_force = float(max_force)
        self.stale_time = float(stale_time)
        self.blend_time = blend_time
        self._previous = None  # (model, K, Kt) being blended out
        self._blend = (0.0, 0.0)  # (elapsed, duration) [s] of the crossover
        self._age = 0.0  # haptic time since the last model [s]
        self.max_damping = float(max_damping)
        self.max_extrapolation = float(max_extrapolation)
        self.fade_time = float(fade_time)
        self.model: LocalContactModel | None = None
        self._K = np.zeros((3, 3))
        self._Kt = np.zeros((3, 3))
        self._last_x = None
        self._last_f = np.zeros(3)
        self._energy = 0.0  # energy absorbed by the environment so far [J] (must stay >= 0)
        self._last_correction = np.zeros(3)
        self._fade_from = None
        self.dissipated = 0.0
        """Energy removed by the passivity controller [J] (diagnostics)."""

    def update(self, model: LocalContactModel) -> None:
        """A new step's model. A non-finite one starts a fade-out instead of being used."""
        values = np.concatenate([np.ravel(v) for v in (model.position, model.force, model.torque, model.stiffness, model.torque_stiffness)])
        if not np.all(np.isfinite(values)):
            self._fade_from = (self._last_f.copy(), None)
            return
        old = self.model
        if old is not None and self._fade_from is None:
            duration = self.blend_time if self.blend_time is not None else min(max(model.time - old.time, 0.0), 0.1)
            self._previous, self._blend = (old, self._K, self._Kt), (0.0, float(duration))
        elif old is not None:  # after a fade-out (stale or non-finite): ramp in from zero, no step up
            zero = LocalContactModel(model.position, np.zeros(3), np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)), model.time)
            duration = self.blend_time if self.blend_time is not None else self.fade_time
            self._previous, self._blend = (zero, zero.stiffness, zero.torque_stiffness), (0.0, float(duration))
        self.model = model
        self._K = _restoring(np.asarray(model.stiffness, float))
        self._Kt = np.asarray(model.torque_stiffness, float)
        self._fade_from = None
        self._age = 0.0

    def _model_force(self, x: np.ndarray, dt: float):
        f, t = self._spring(self.model, self._K, self._Kt, x)
        if self._previous is not None:
            elapsed, duration = self._blend
            elapsed += dt
            s = 1.0 if duration <= 0.0 else min(elapsed / duration, 1.0)
            if s < 1.0:
                f_old, t_old = self._spring(*self._previous, x)
                f, t = (1.0 - s) * f_old + s * f, (1.0 - s) * t_old + s * t
                self._blend = (elapsed, duration)
            else:
                self._previous = None
        return f, t

    def _spring(self, m: LocalContactModel, K: np.ndarray, Kt: np.ndarray, x: np.ndarray):
        """The clamped, push-only, capped spring of one model at x."""
        dx = x - m.position
        n = np.linalg.norm(dx)
        if n > self.max_extrapolation:
            dx *= self.max_extrapolation / n
        f = m.force + K @ dx
        t = m.torque + Kt @ dx
        f0n = np.linalg.norm(m.force)
        if f0n > 0.0:
            push = m.force / f0n
            if f @ push < 0.0:  # contact only pushes
                return np.zeros(3), np.zeros(3)
        elif np.allclose(K, 0.0):
            return np.zeros(3), np.zeros(3)
        fn = np.linalg.norm(f)
        if fn > self.max_force:
            scale = self.max_force / fn
            f, t = f * scale, t * scale
        return f, t

    def force(self, x, dt: float = 1e-3):
        """(force [N], torque [N m]) on the tool at position x [m], one haptic tick of dt [s]."""
        x = np.asarray(x, float)
        if not np.all(np.isfinite(x)):
            x = self._last_x if self._last_x is not None else np.zeros(3)
        self._age += dt
        if self._fade_from is None and self.model is not None and self._age > self.stale_time:
            self._fade_from = (self._last_f.copy(), None)  # stale: fade from what the hand feels now
        if self._fade_from is not None or self.model is None:
            f = self._fade(dt)
            t = np.zeros(3)
        else:
            f, t = self._model_force(x, dt)
        model_f = f.copy()
        if self._last_x is not None:
            step = x - self._last_x
            # Energy the environment absorbed over the last tick (zero-order hold of the last force)
            # and what last tick's correction removed of it.
            self._energy -= float(self._last_f @ step)
            self.dissipated -= float(self._last_correction @ step)
            if self._energy < 0.0 and step @ step > 0.0:
                # It gave back more than it took: a damper b (force -b v) that removes the excess
                # over the next tick if the hand keeps moving as it did; the observer books what it
                # really removes then (nothing counted twice). b is capped at max_damping so the
                # correction stays a smooth viscous force, never a spike; any rest carries over.
                b = min(-self._energy * dt / float(step @ step), self.max_damping)
                f = f - b * (step / dt)
        fn = np.linalg.norm(f)
        if fn > self.max_force:
            f = f * (self.max_force / fn)
        self._last_correction = f - model_f
        self._last_x = x.copy()
        self._last_f = f.copy()
        return f, t


    def _fade(self, dt: float) -> np.ndarray:
        if self._fade_from is None:
            return np.zeros(3)
        f_start, elapsed = self._fade_from
        elapsed = 0.0 if elapsed is None else elapsed + dt
        self._fade_from = (f_start, elapsed)
        return f_start * max(0.0, 1.0 - elapsed / self.fade_time)
