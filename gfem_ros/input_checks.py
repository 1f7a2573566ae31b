"""What the node accepts from a device and from cut-line senders (pure Python, no ROS).

A haptic session puts a hand in the loop: a glitching device must never teleport the tool into
the tissue. Every pose passes `PoseGate.check`; a rejected one is dropped (the last good pose
stays), counted and logged with its reason.
"""

from __future__ import annotations

import numpy as np

import msg_adapters as adapt


class PoseGate:
    """Accepts a device pose or says why not.

    frame: the frame poses must be given in ("" in a message means unset and is accepted).
    bounds: (lo, hi) [m] of the scene; positions farther than `margin` [m] outside are refused.
    max_jump: [m] farther than this from the last accepted pose is a glitch, unless the device
        stays there: `settle` consecutive poses within max_jump of each other are accepted as
        the new position (a device re-homed or a pose offset changed), with a warning. The limit
        grows by `max_speed` [m/s] times the time since the last accepted pose (stamps, or
        arrival when unstamped): a node that skipped poses while busy must not see a normal
        hand motion as a jump.
    max_lead: [s] stamps further ahead of the node's clock are refused; stamps older than the
        last accepted one are refused (out of order). A zero stamp means unstamped: accepted.
    max_age: [s] stamps further behind the node's clock are refused (a replayed or stalled
        stream: a wrench answering it would carry a stale stamp); 0 turns the check off.
    `refused` names the class of the last refusal ("too_old", "out_of_order", ...; "" when
    the last pose was accepted), for counters.
    """

    def __init__(self, frame: str, bounds, margin: float = 0.1, max_jump: float = 0.02, max_lead: float = 0.5,
                 settle: int = 20, quaternion_tol: float = 1e-2, max_speed: float = 2.0, max_age: float = 0.0):
        self.frame = frame
        self.lo, self.hi = (np.asarray(b, float) for b in bounds)
        self.margin, self.max_jump, self.max_lead, self.settle = float(margin), float(max_jump), float(max_lead), int(settle)
        self.quaternion_tol = float(quaternion_tol)
        self.max_speed = float(max_speed)
        self.max_age = float(max_age)
        self.refused = ""
        self.last_time = None
        self.last_position = None
        self.last_stamp = 0.0
        self._candidate, self._candidate_count = None, 0
        self.resettled = 0

    def carry_over(self, previous: PoseGate) -> PoseGate:
        """This gate (new limits) with the stream state of `previous`: the last accepted pose,
        its time and stamp, so a parameter change neither forgets the order nor the jump origin."""
        self.last_position, self.last_time, self.last_stamp = previous.last_position, previous.last_time, previous.last_stamp
        return self

    def check(self, position, quaternion, stamp: float, frame: str, now: float) -> tuple[bool, str]:
        """(accepted, reason) for a pose already mapped to the scene frame; `now` in seconds."""
        ok, reason, self.refused = self._check(position, quaternion, stamp, frame, now)
        return ok, reason

    def _check(self, position, quaternion, stamp, frame, now) -> tuple[bool, str, str]:
        ok, reason = adapt.pose_is_valid(position, quaternion, self.quaternion_tol)
        if not ok:
            return False, reason, "invalid"
        if frame and frame != self.frame:
            return False, f"frame_id is {frame!r}; poses must be in {self.frame!r} (parameter pose_frame)", "frame"
        if stamp > 0.0:
            if stamp > now + self.max_lead:
                return False, f"stamp is {stamp - now:.3f} s in the future (more than max_stamp_lead {self.max_lead:g} s)", "future"
            if self.max_age > 0.0 and stamp < now - self.max_age:
                return False, (f"stamp is {now - stamp:.3f} s old (more than max_stamp_age {self.max_age:g} s; "
                               "replaying a bag? gfem play --restamp)"), "too_old"
            if stamp < self.last_stamp:
                return False, f"stamp is {self.last_stamp - stamp:.6f} s older than the last accepted pose (out of order)", "out_of_order"
        p = np.asarray(position, float)
        outside = np.maximum(self.lo - p, p - self.hi).max()
        if outside > self.margin:
            return False, (f"position {np.round(p, 4).tolist()} m is {outside:.3f} m outside the scene "
                           f"(more than workspace_margin {self.margin:g} m)"), "workspace"
        if self.last_position is not None:
            jump = float(np.linalg.norm(p - self.last_position))
            t = stamp if stamp > 0.0 else now
            elapsed = max(t - self.last_time, 0.0) if self.last_time is not None else 0.0
            if jump > self.max_jump + self.max_speed * elapsed:
                if self._candidate is not None and np.linalg.norm(p - self._candidate) <= self.max_jump:
                    self._candidate_count += 1
                else:
                    self._candidate, self._candidate_count = p, 1
                if self._candidate_count < self.settle:
                    return False, (f"position jumped {1e3 * jump:.1f} mm since the last pose (more than max_pose_jump "
                                   f"{1e3 * self.max_jump:g} mm)"), "jump"
                self.resettled += 1  # it stayed there: a real move, not a glitch
        self._candidate, self._candidate_count = None, 0
        self.last_position = p
        self.last_time = stamp if stamp > 0.0 else now
        if stamp > 0.0:
            self.last_stamp = stamp
        return True, "", ""


def check_cut_line(polyline: np.ndarray, frame: str, world_frame: str, bounds, margin: float) -> str | None:
    """Why a cut line is refused (None: accepted): frame, size, finiteness, and whether it comes
    anywhere near the body (a line entirely away from it would cut nothing)."""
    if frame and frame != world_frame:
        return f"frame_id {frame!r} is not {world_frame!r}"
    pts = np.asarray(polyline, float)
    if pts.ndim != 2 or pts.shape[0] < 2:
        return f"a cut line needs at least 2 points, got {len(pts)}"
    if not np.all(np.isfinite(pts)):
        return "cut line has non-finite points"
    lo, hi = (np.asarray(b, float) for b in bounds)
    if np.any(pts.min(axis=0) > hi + margin) or np.any(pts.max(axis=0) < lo - margin):
        return f"cut line {np.round(pts.min(axis=0), 4).tolist()}..{np.round(pts.max(axis=0), 4).tolist()} m misses the body"
    return None


POSE_COUNTS = ("poses_received", "poses_rejected", "poses_too_old", "pose_resettles")
"""What `take_pose` counts."""


def take_pose(gate: PoseGate, msg, scale: float, offset, now: float, counts: dict, name: str, logger):
    """A device's PoseStamped through `gate`: (position [m] in the scene frame, quaternion), or
    None when refused. `scale` and `offset` map the device's position into the scene
    (pose_scale, pose_offset); `now` [s] is the reader's clock. Counts `POSE_COUNTS` into
    `counts` and warns `logger` (an rclpy logger, at most once a second per kind) why a pose of
    instrument `name` was refused, or that the gate re-settled on a real move."""
    position, quaternion, stamp, frame = adapt.pose_from_msg(msg)
    position = scale * position + np.asarray(offset, float)
    settled = gate.resettled
    ok, reason = gate.check(position, quaternion, stamp, frame, now)
    if not ok:
        counts["poses_rejected"] += 1
        counts["poses_too_old"] += gate.refused == "too_old"
        # One line per second at most (a glitching device can send a thousand a second); the
        # counters count every one.
        logger.warning(f"{name} pose rejected: {reason}", throttle_duration_sec=1.0)
        return None
    if gate.resettled != settled:
        counts["pose_resettles"] += 1
        logger.warning(f"{name}: the device stayed {gate.settle} poses away from the last accepted pose: "
                       "taken as a real move (re-homed device?)", throttle_duration_sec=1.0)
    counts["poses_received"] += 1
    return position, quaternion
