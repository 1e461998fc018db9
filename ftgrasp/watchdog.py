"""The watchdog: every tick, before anything is computed or written, the evidence that the cell is what the
controller thinks it is.

A control law trusts three streams: the F/T samples, the arm's measured pose and the gripper's state. Each can
fail in a way that still looks like data — a sensor stream that repeats its last values under fresh sequence
numbers, a clock that runs backwards or ahead, an arm that no longer follows its setpoint or whose reading jumps,
a loop too slow to keep its deadlines, a gripper that lost its air — and a law fed such data keeps moving: an
approach that never sees the contact presses on past every ceiling. `Watchdog` holds what the checks need to
remember from tick to tick and raises `SafetyFault` on the tick whose reading completes the evidence, before that
tick writes a setpoint; the session then stops where it is. Each message is one line: what was seen, the limit,
and the profile key that sets it.

The checks and their order (`Watchdog.check`): the sample itself (NaN, range, saturation), its sequence number
(going back, standing still), its stamp (going back, from the future, too old), the loop (reads that took too
long, a run of overruns), the arm (a jump in its reading), the values (frozen while the arm moves), the arm again
(a following error) and the gripper (supply pressure). The thresholds are ``loop.*``, ``limits.*`` and
``watchdog.*`` (`ftgrasp.profile.WatchdogSettings`, where each default's reason is given).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ftgrasp import spatial
from ftgrasp.errors import SafetyFault
from ftgrasp.hal import GripperState, WrenchSample
from ftgrasp.profile import Profile

Array = NDArray[np.float64]


def _mm(x: float) -> str:
    return f"{x * 1e3:.1f} mm"


def _ms(x: float) -> str:
    return f"{x * 1e3:.0f} ms"


def _deg(x: float) -> str:
    return f"{math.degrees(x):.2f} deg"


def _limit_mm(x: float) -> str:
    """A limit as the profile would write it: 10 mm, 0.5 mm, 3.4 mm."""
    return f"{round(x * 1e3, 3):g} mm"


def _limit_deg(x: float) -> str:
    return f"{round(math.degrees(x), 3):g} deg"


class Watchdog:
    """The watchdog of one session: ``profile``'s thresholds, ``E`` the flange → tool transform (the tool frame S
    is where following error and arm motion are measured: the limits on setpoints apply there too).

    State kept between ticks (and between the motions of a session, so that a fault between two motions shows on
    the first tick of the second): the last sequence number and stamp, how long the sequence has stood still, the
    run of identical samples and how far the tool moved meanwhile, whether the sensor has shown its noise, the
    last measured and commanded tool pose and when it was read, and the latest run of overrun deadlines."""

    def __init__(self, profile: Profile, E: Array) -> None:
        self.loop = profile.loop
        self.limits = profile.limits
        self.settings = profile.watchdog
        #: The tool's lever from the flange (m): a turn moves the sensor by this much per radian (`check_frozen`).
        self.lever = float(np.linalg.norm(np.asarray(E, dtype=float)[:3, 3]))
        lp = profile.loop
        # period ticks of the sensor's own stand-still allowed: stale_ticks, and at least stale_time
        self.stale_limit = max(lp.stale_ticks, math.ceil(lp.stale_time / lp.period - 1e-9))
        self.last_seq = -1
        self.stale = 0
        self.last_stamp = -math.inf
        self.last_wrench: Array | None = None
        #: True once two new samples taken with the setpoint still differed (`check_frozen`).
        self.noisy = False
        self.frozen_count = 0  # consecutive new samples identical to the first of the run
        self.frozen_travel = 0.0  # how far the tool moved (m) over them
        self.last_tool: Array | None = None  # measured tool pose at the previous tick
        self.last_cmd: Array | None = None  # commanded tool pose at the previous tick
        self.last_time = 0.0
        self.overrun_run = 0  # deadlines skipped in a row just before the current tick

    # --- the tick -----------------------------------------------------------------------------------------
    def check(self, sample: WrenchSample, ft_now: float, tool: Array, cmd: Array, now: float,
              skipped: int, grip: GripperState | None, read_time: float = 0.0) -> None:
        """All checks of one tick, in order; raises `SafetyFault` at the first that fails.

        ``sample`` the F/T reading and ``ft_now`` now on its time base (s); ``tool`` the measured and ``cmd`` the
        last commanded tool pose (4x4, base: the flange's times E) and ``now`` the session's time (s);
        ``skipped`` the deadlines the loop skipped as overruns just before this tick (`TickTiming.skipped`);
        ``grip`` the gripper's state, or None without a gripper; ``read_time`` how long this tick's reads took
        (s, on the loop's clock: 0 on the sim clock)."""
        w, seq = sample.wrench, sample.seq
        self.check_sample(w, seq, sample.saturated, sample.status)
        new = self.check_sequence(seq)
        self.check_stamp(sample.stamp, ft_now, seq)
        moved, turned, elapsed = self._motion(tool, now)
        self.check_read_time(read_time)
        self.check_overruns(skipped)
        self.check_jump(moved, turned, elapsed)
        self.check_frozen(w, seq, new, moved, turned, cmd)
        self.check_following(tool, cmd)
        if grip is not None:
            self.check_pressure(grip)
        self.last_tool, self.last_cmd, self.last_time = tool, cmd, now

    # --- the sample ---------------------------------------------------------------------------------------
    def check_sample(self, w: Array, seq: int, saturated: bool, status: int) -> None:
        """NaN or inf, a raw value beyond the sensor's range, a saturated gauge: the wrench is unusable."""
        if not (math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2]) and math.isfinite(w[3])
                and math.isfinite(w[4]) and math.isfinite(w[5])):
            raise SafetyFault("the F/T sensor sent a sample with NaN or inf; check the sensor and its cable",
                              {"wrench": w.tolist(), "seq": seq})
        lim = self.limits
        if (max(abs(w[0]), abs(w[1]), abs(w[2])) > lim.sensor_force_range
                or max(abs(w[3]), abs(w[4]), abs(w[5])) > lim.sensor_torque_range):
            raise SafetyFault("the F/T sample is out of the sensor's range (limits.sensor_force_range "
                              f"{lim.sensor_force_range:g} N, sensor_torque_range {lim.sensor_torque_range:g} N*m)",
                              {"wrench": w.tolist(), "seq": seq})
        if saturated:
            raise SafetyFault("the F/T sensor is saturated (a gauge at its limit); the wrench is unusable",
                              {"wrench": w.tolist(), "seq": seq, "status": status})

    def check_sequence(self, seq: int) -> bool:
        """A sequence number that goes back (a restarted or replayed stream), or that stands still for
        ``loop.stale_ticks`` ticks and ``loop.stale_time``. Returns whether the sample is new."""
        if seq < self.last_seq:
            raise SafetyFault(f"the F/T sequence number went back from {self.last_seq} to {seq} (it may only "
                              "increase): the sensor's stream restarted or replays old samples",
                              {"seq": seq, "previous_seq": self.last_seq})
        if seq == self.last_seq:
            self.stale += 1
            if self.stale >= self.stale_limit:
                raise SafetyFault(f"the F/T sensor stopped: sequence number {seq} has not advanced for "
                                  f"{self.stale} ticks; check its link", {"seq": seq, "ticks": self.stale})
            return False
        self.stale = 0
        self.last_seq = seq
        return True

    def check_stamp(self, stamp: float, now: float, seq: int) -> None:
        """A stamp that goes back, one ahead of the clock by more than ``watchdog.max_stamp_lead``, or a sample
        older than ``loop.max_sample_age``. Stamps and ``now`` share the driver's time base
        (`ftgrasp.hal.WrenchSample`), so a good sample is never ahead and never earlier than the one before."""
        if stamp < self.last_stamp:
            raise SafetyFault(f"the F/T sample's stamp went back {_ms(self.last_stamp - stamp)} (from "
                              f"{self.last_stamp:.3f} s to {stamp:.3f} s; stamps may never decrease): the sensor's "
                              "time base jumped or it replays old samples",
                              {"stamp": stamp, "previous_stamp": self.last_stamp, "seq": seq})
        lead = stamp - now
        limit = self.settings.max_stamp_lead
        if lead > limit:
            raise SafetyFault(f"the F/T sample is stamped {_ms(lead)} in the future (limit watchdog.max_stamp_lead "
                              f"{_ms(limit)}): its clock is not the controller's", {"lead_s": lead, "seq": seq})
        self.last_stamp = stamp
        age = now - stamp
        if age > self.loop.max_sample_age:
            raise SafetyFault(f"the F/T sample is {age * 1e3:.0f} ms old (limit loop.max_sample_age "
                              f"{self.loop.max_sample_age * 1e3:.0f} ms); the sensor's stream stalled",
                              {"age_s": age, "seq": seq})

    # --- the values ---------------------------------------------------------------------------------------
    def check_frozen(self, w: Array, seq: int, new: bool, moved: float, turned: float, cmd: Array) -> None:
        """Values that stopped updating while the sequence number goes on: all six axes exactly identical over
        ``watchdog.frozen_samples`` new samples while the tool moved at least ``watchdog.frozen_travel``.

        The check rests on the sensor's noise, so it is armed once the sensor has shown it: two new samples
        that differ while the setpoint stood still (a real sensor does so within its first ticks at rest, the
        bias; an exact simulation, or an emulator without noise, never does, and may repeat values by right).
        Rotation counts as travel at the tool's length from the flange (|E|), where a turn moves the sensor."""
        s = self.settings
        if self.frozen_count:
            self.frozen_travel += moved + self.lever * turned
        if not new:
            return
        last = self.last_wrench
        same = last is not None and bool(np.array_equal(w, last))
        if not same:
            still = self.last_cmd is not None and bool(np.array_equal(cmd, self.last_cmd))
            if last is not None and still:
                self.noisy = True
            self.last_wrench = w.copy()
            self.frozen_count, self.frozen_travel = 1, 0.0
            return
        self.frozen_count += 1
        if (self.noisy and self.frozen_count >= s.frozen_samples and self.frozen_travel >= s.frozen_travel):
            raise SafetyFault(
                f"the F/T wrench is frozen: all six axes identical over {self.frozen_count} new samples while the "
                f"tool moved {_mm(self.frozen_travel)} (limit watchdog.frozen_samples {s.frozen_samples}, "
                f"watchdog.frozen_travel {_limit_mm(s.frozen_travel)}): the sensor's values stopped updating",
                {"wrench": w.tolist(), "seq": seq, "samples": self.frozen_count, "travel_m": self.frozen_travel})

    # --- the loop -----------------------------------------------------------------------------------------
    def check_read_time(self, read_time: float) -> None:
        """A tick whose reads (F/T, arm, gripper) took longer than ``watchdog.max_read_time``: it would act on
        readings that old, and a device that answers that slowly on every tick keeps the loop from its rate (the
        loop counts the deadlines it then skips, `check_overruns`, only on the next tick)."""
        limit = self.settings.max_read_time
        if read_time > limit:
            raise SafetyFault(f"this tick's reads took {_ms(read_time)} (limit watchdog.max_read_time {_ms(limit)}): "
                              "a device answers too slowly for the loop", {"read_time_s": read_time})

    def check_overruns(self, skipped: int) -> None:
        """A run of overruns longer than ``watchdog.max_overrun_time``: the deadlines the loop skipped in a row just
        before this tick (`TickTiming.skipped`; the loop skips a late deadline rather than catch it up,
        `ftgrasp.loop`), during which no tick ran: the law and the arm saw nothing new for that long. A tick that
        runs ends the run; a loop that runs late on every tick still runs, and a read that makes it so is
        `check_read_time`'s."""
        self.overrun_run = skipped
        if skipped == 0:
            return
        run = skipped * self.loop.period
        limit = self.settings.max_overrun_time
        if run > limit + 1e-12:
            raise SafetyFault(f"the loop missed {skipped} deadlines in a row ({_ms(run)} of {_ms(self.loop.period)} "
                              f"ticks with none run; limit watchdog.max_overrun_time {_ms(limit)}): the process "
                              "stalled or the machine is too slow for loop.period",
                              {"overruns": skipped, "period_s": self.loop.period})

    # --- the arm ------------------------------------------------------------------------------------------
    def _motion(self, tool: Array, now: float) -> tuple[float, float, float]:
        """How far (m) and through what angle (rad) the measured tool moved since the previous tick, and the
        time that took (s); zeros on the first tick."""
        last = self.last_tool
        if last is None:
            return 0.0, 0.0, 0.0
        d = tool[:3, 3] - last[:3, 3]
        moved = math.sqrt(float(d @ d))
        turned = spatial.rotation_angle(last[:3, :3].T @ tool[:3, :3])
        return moved, turned, max(0.0, now - self.last_time)

    def check_jump(self, moved: float, turned: float, elapsed: float) -> None:
        """A jump in the measured pose between two ticks beyond what the setpoints allow: ``limits.max_speed``
        (``max_angular_speed``) over the time since the previous reading, plus ``watchdog.max_pose_jump``
        (``max_turn_jump``) for the servo catching up. A reading that jumps is not the arm."""
        s, lim = self.settings, self.limits
        allowed = lim.max_speed * elapsed + s.max_pose_jump
        if moved > allowed:
            raise SafetyFault(f"the arm's measured pose jumped {_mm(moved)} in {_ms(elapsed)} (limit "
                              f"{_limit_mm(allowed)}: limits.max_speed over the tick plus watchdog.max_pose_jump "
                              f"{_limit_mm(s.max_pose_jump)}): its reading is not to be trusted",
                              {"jump_m": moved, "limit_m": allowed, "elapsed_s": elapsed})
        allowed = lim.max_angular_speed * elapsed + s.max_turn_jump
        if turned > allowed:
            raise SafetyFault(f"the arm's measured pose turned {_deg(turned)} in {_ms(elapsed)} (limit "
                              f"{_limit_deg(allowed)}: limits.max_angular_speed over the tick plus "
                              f"watchdog.max_turn_jump {_limit_deg(s.max_turn_jump)}): its reading is not to be "
                              "trusted",
                              {"turn_rad": turned, "limit_rad": allowed, "elapsed_s": elapsed})

    def check_following(self, tool: Array, cmd: Array) -> None:
        """The measured tool frame further from the last commanded one than ``watchdog.max_following_error``
        (position) or ``watchdog.max_following_angle`` (rotation): the arm is not following its setpoints."""
        s = self.settings
        d = tool[:3, 3] - cmd[:3, 3]
        error = math.sqrt(float(d @ d))
        if error > s.max_following_error:
            raise SafetyFault(f"the arm is {_mm(error)} from its setpoint (limit watchdog.max_following_error "
                              f"{_limit_mm(s.max_following_error)}): it is not following",
                              {"error_m": error, "limit_m": s.max_following_error,
                               "measured_m": tool[:3, 3].tolist(), "setpoint_m": cmd[:3, 3].tolist()})
        angle = spatial.rotation_angle(cmd[:3, :3].T @ tool[:3, :3])
        if angle > s.max_following_angle:
            raise SafetyFault(f"the arm is turned {_deg(angle)} from its setpoint (limit watchdog.max_following_angle "
                              f"{_limit_deg(s.max_following_angle)}): it is not following",
                              {"error_rad": angle, "limit_rad": s.max_following_angle})

    # --- the gripper --------------------------------------------------------------------------------------
    def check_pressure(self, grip: GripperState) -> None:
        """A supply pressure loss on any tick (``watchdog.gripper_pressure``): the fingers no longer hold or
        close, whatever the motion, and a close that goes on would report a part it does not have."""
        if self.settings.gripper_pressure and not grip.pressure_ok:
            raise SafetyFault("the gripper lost its supply pressure (its pressure switch opened; "
                              "watchdog.gripper_pressure): the fingers no longer hold",
                              {"opening": grip.opening, "open_switch": grip.open_switch,
                               "closed_switch": grip.closed_switch,
                               "commanded": grip.commanded.value if grip.commanded is not None else None})
