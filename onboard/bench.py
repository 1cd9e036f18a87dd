"""The bench check before a first real flight: `onboard --vehicle serial:/dev/ttyUSB0:57600 --bench`.

The motors are never started: the check sends no MOTORS packet and no control packet at
all, and reports a failure if the HLP says they run. It checks, and prints as a pass/fail
table (docs/hardware.md):

* the link — BAUDRATE and SUBSCRIPTION acknowledged (ETH asctec_hl: the ACK echoes the flag
  byte), IMU and STATUS at their subscribed rates, the HLP's timesync offset (STATUS), the
  CRC error rate of the downlink (our parser) and of the uplink (the HLP's rx_packets vs
  rx_packets_good);
* the IMU's sign conventions — the operator tilts the vehicle by hand as prompted (right side
  down, nose down, nose left: +roll, +pitch, +yaw in Tandem's body frame, x forward, y left,
  z up); the axis that moved and its sign, and the gyro's integral over the motion, must be
  the asked ones; with a mocap stream the Vicon pose is the reference and the IMU must agree
  with it within 5°;
* the Vicon object — present in the stream under the expected name, at its rate.

`BenchCheck` is the algorithm (no I/O, no clock: bytes and times in, bytes out, like the
OnboardNode); `run_bench` is the thin driver with the real transports.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from onboard.links.asctec import protocol as hl
from onboard.links.vicon import ViconError, decode_frame
from onboard.model import quaternion as quat


class BenchError(Exception):
    """The bench check could not run (a link that does not open)."""


@dataclasses.dataclass(frozen=True)
class BenchSettings:
    imu_period_ms: int = 10               # 100 Hz, as flown
    status_period_ms: int = 100
    baud: int = 57600
    link_window_s: float = 5.0            # rates and error counts are measured over this
    settle_s: float = 0.5                 # after the subscription is acknowledged
    ack_timeout_s: float = 1.0
    ack_tries: int = 3
    rate_tolerance: float = 0.15          # measured rate within ±15 % of the subscribed one
    crc_error_max: float = 0.01           # at most 1 % of frames with a bad CRC
    timesync_max_us: int = 10000          # the IMU timestamps' error budget at 100 Hz
    tilt_min_rad: float = math.radians(15.0)   # a hand tilt counts beyond this
    level_rad: float = math.radians(5.0)       # ... and is back within this
    still_s: float = 0.5                  # a step's zero is taken once the vehicle was still this long
    still_rad: float = math.radians(1.0)  # ... within this on every axis (IMU and reference)
    step_timeout_s: float = 20.0
    vicon_agree_rad: float = math.radians(5.0)
    vicon_rate_min_hz: float = 40.0       # Vicon Tracker streams at 50–100 Hz
    signs: bool = True                    # run the hand-tilt sign test


# the sign test: (row name, axis index into roll/pitch/yaw, prompt)
SIGN_STEPS = (("IMU roll sign", 0, "tilt the vehicle RIGHT side down by about 25 deg, hold 1 s, bring it back level"),
              ("IMU pitch sign", 1, "tilt the vehicle NOSE down by about 25 deg, hold 1 s, bring it back level"),
              ("IMU yaw sign", 2, "turn the vehicle's nose LEFT (counter-clockwise from above) by about 25 deg, "
                                  "hold 1 s, turn it back"))
_AXES = ("roll", "pitch", "yaw")
_RATE = ("p", "q", "r")
_FLAG_BAUD, _FLAG_SUB = 0x03, 0x05        # ACK request bit 0 set; told apart by the echo


@dataclasses.dataclass
class Row:
    name: str
    ok: bool
    detail: str


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class BenchCheck:
    def __init__(self, settings: BenchSettings = BenchSettings(), mocap_object: str | None = None):
        self.s = settings
        self.mocap_object = mocap_object          # None: no mocap stream given
        self.parser = hl.FrameParser("downlink")
        self.rows: dict[str, Row] = {}
        self.prompts: list[str] = []              # for the operator, in order (the driver prints them)
        self.done = False
        self._pending: list[bytes] = []
        self._t0: float | None = None
        self._acked = {_FLAG_BAUD: None, _FLAG_SUB: None}
        self._sent = {_FLAG_BAUD: (0, -math.inf), _FLAG_SUB: (0, -math.inf)}   # tries, last time
        self._window: tuple[float, float] | None = None
        self._imu_t: list[float] = []
        self._status: list[hl.Status] = []
        self._status_t: list[float] = []
        self._bad0 = self._seen0 = 0
        self._counted0 = False                    # the parser's counters taken at the window's start
        self._imu: list[tuple] = []               # (t, roll, pitch, yaw, p, q, r)
        self._vicon: list[tuple] = []             # (t, roll, pitch, yaw)
        self._vicon_names: set[str] = set()
        self._vicon_datagrams = 0
        self._step = 0
        self._step_t0: float | None = None
        self._step_base = None
        self._step_phase = "wait"                 # wait (for the tilt) → back (to level)
        self._still_t0: float | None = None       # since when the next step waits for stillness
        self._still_hint = False
        self._motors_seen_running = False

    # -- inputs ------------------------------------------------------------------------
    def receive_vehicle(self, data: bytes, t_s: float) -> None:
        for pkt, _ in self.parser.feed_frames(data):
            if type(pkt) is hl.Imu:
                # the HLP's own timestamp for the gyro integral: frames read in one batch (a late
                # wake-up of the ground computer) arrive with one arrival time
                self._imu.append((t_s, pkt.roll_rad, pkt.pitch_rad, pkt.yaw_rad, *pkt.angular_velocity_body_rad_s,
                                  pkt.timestamp_us * 1e-6))
                self._imu_t.append(t_s)
            elif type(pkt) is hl.Status:
                self._status.append(pkt)
                self._status_t.append(t_s)
                if pkt.motors != hl.MotorState.OFF:
                    self._motors_seen_running = True
            elif type(pkt) is hl.Ack:
                for flag in self._acked:
                    if pkt.flag == flag and self._acked[flag] is None:
                        self._acked[flag] = t_s
            elif type(pkt) is hl.TimeSync and pkt.ts1_us == 0:
                # the HLP's clock-sync request: answer with our time (ETH sdk.c), as in flight
                self._pending.append(hl.encode_uplink(hl.TimeSync(pkt.tc1_us, int(t_s * 1e6))))

    def receive_mocap(self, datagram: bytes, t_s: float) -> None:
        self._vicon_datagrams += 1
        try:
            frame = decode_frame(datagram)
        except ViconError:
            return
        for obj in frame.objects:
            self._vicon_names.add(obj.name)
        obj = frame.find(self.mocap_object) if self.mocap_object else None
        if obj is not None:
            r, p, y = quat.to_euler(obj.quaternion)
            self._vicon.append((t_s, float(r), float(p), float(y)))

    # -- the check ---------------------------------------------------------------------
    def tick(self, t_s: float) -> bytes:
        """Advance the check to `t_s`; the uplink bytes to send now."""
        out, self._pending = self._pending, []
        if self.done:
            return b"".join(out)
        if self._t0 is None:
            self._t0 = t_s
        s = self.s
        for flag, pkt in ((_FLAG_BAUD, hl.Baudrate(1, s.baud)),
                          (_FLAG_SUB, hl.Subscription(imu_period_ms=s.imu_period_ms, rc_period_ms=0,
                                                      debug_period_ms=0, gps_period_ms=0,
                                                      status_period_ms=s.status_period_ms))):
            tries, last = self._sent[flag]
            if self._acked[flag] is None and tries < s.ack_tries and t_s - last >= s.ack_timeout_s:
                out.append(hl.encode_uplink(pkt, ack=True, flag=flag))
                self._sent[flag] = (tries + 1, t_s)
        self._link_phase(t_s)
        if s.signs:
            self._sign_phase(t_s)
        link_done = "link: IMU rate" in self.rows
        signs_done = not s.signs or self._step >= len(SIGN_STEPS)
        if link_done and signs_done:
            self._finish()
        return b"".join(out)

    def _gave_up(self, flag: int, t_s: float) -> bool:
        tries, last = self._sent[flag]
        return self._acked[flag] is None and tries >= self.s.ack_tries and t_s - last >= self.s.ack_timeout_s

    def _link_phase(self, t_s: float) -> None:
        s = self.s
        if self._window is None:
            sub = self._acked[_FLAG_SUB]
            if sub is None and not self._gave_up(_FLAG_SUB, t_s):
                return
            start = (sub if sub is not None else t_s) + s.settle_s
            self._window = (start, start + s.link_window_s)
            return
        start, end = self._window
        if not self._counted0 and t_s >= start:
            self._counted0 = True
            self._bad0, self._seen0 = self.parser.bad_crc, self.parser.frames_seen
        if t_s < end or "link: IMU rate" in self.rows:
            return
        span = end - start
        for name, flag, what in (("link: BAUDRATE acknowledged", _FLAG_BAUD, "BAUDRATE"),
                                 ("link: SUBSCRIPTION acknowledged", _FLAG_SUB, "SUBSCRIPTION")):
            t_ack = self._acked[flag]
            tries = self._sent[flag][0]
            self.rows[name] = (Row(name, True, f"ACK after {tries} send(s)") if t_ack is not None else
                               Row(name, False, f"no ACK to {what} after {tries} tries "
                                   "(check the XBee pairing, the baud rate and the HLP firmware)"))
        imu_n = sum(1 for t in self._imu_t if start <= t < end)
        st_n = sum(1 for t in self._status_t if start <= t < end)
        for name, n, period, what in (("link: IMU rate", imu_n, s.imu_period_ms, "IMU"),
                                      ("link: STATUS rate", st_n, s.status_period_ms, "STATUS")):
            want = 1000.0 / period
            got = n / span
            ok = abs(got - want) <= s.rate_tolerance * want
            hint = ""
            if not ok and what == "IMU" and got > 0 and abs(got - 1000.0 / 20) <= s.rate_tolerance * 50:
                hint = ": the HLP's default 20 ms period, the IMU subscription was not taken"
            elif not ok and got == 0:
                hint = f": no {what} packets"
            self.rows[name] = Row(name, ok, f"{got:.1f} Hz, subscribed {want:.0f} Hz{hint}")
        bad = self.parser.bad_crc - self._bad0
        seen = self.parser.frames_seen - self._seen0
        rate = bad / seen if seen else 0.0
        name = "link: downlink CRC errors"
        self.rows[name] = Row(name, seen > 0 and rate <= s.crc_error_max,
                              f"{bad} of {seen} frames ({100 * rate:.1f} %, at most {100 * s.crc_error_max:g} %)"
                              + (" — interference, a baud mismatch or a loose connector" if rate > s.crc_error_max else ""))
        name = "link: uplink CRC errors"
        if self._status:
            st = self._status[-1]
            up_bad = st.rx_packets - st.rx_packets_good
            up_rate = up_bad / st.rx_packets if st.rx_packets else 0.0
            self.rows[name] = Row(name, st.rx_packets > 0 and up_rate <= s.crc_error_max,
                                  f"HLP: {st.rx_packets_good} of {st.rx_packets} packets good ({100 * up_rate:.1f} % bad)")
            name = "link: timesync offset"
            off = st.timesync_offset_us
            self.rows[name] = Row(name, abs(off) <= s.timesync_max_us,
                                  f"{off / 1000:.2f} ms (at most {s.timesync_max_us / 1000:g} ms)")
        else:
            self.rows[name] = Row(name, False, "no STATUS packet: the HLP's counters are unknown")
            self.rows["link: timesync offset"] = Row("link: timesync offset", False, "no STATUS packet")
        name = "motors: off"
        self.rows[name] = Row(name, not self._motors_seen_running and bool(self._status),
                              "STATUS reports the motors off" if not self._motors_seen_running else
                              "STATUS reports the motors running: stop them (R/C) before the bench check")
        if self.mocap_object is not None:
            n = sum(1 for v in self._vicon if start <= v[0] < end)
            name = "Vicon object"
            if not self._vicon_datagrams:
                self.rows[name] = Row(name, False, "no Vicon datagrams (Tracker's UDP object stream on? port?)")
            elif not self._vicon:
                seen_names = ", ".join(sorted(self._vicon_names)) or "none"
                self.rows[name] = Row(name, False, f"no object {self.mocap_object!r} in the stream (seen: {seen_names})")
            else:
                self.rows[name] = Row(name, True, f"{self.mocap_object!r} present")
            name = "Vicon rate"
            hz = n / span
            self.rows[name] = Row(name, hz >= s.vicon_rate_min_hz,
                                  f"{hz:.1f} Hz of {self.mocap_object!r} (at least {s.vicon_rate_min_hz:g} Hz)")

    # the hand-tilt sign test
    def _reference(self):
        """The operator's motion: the Vicon pose when a stream with the object is there, else the IMU."""
        if self._vicon:
            return "Vicon", self._vicon[-1][1:4]
        if self._imu:
            return "IMU", self._imu[-1][1:4]
        return None, None

    def _still_and_level(self, t_s: float) -> bool:
        """Whether the vehicle is level (roll and pitch within level_rad) and the IMU and the
        reference have stayed within still_rad on every axis for the last still_s: the zero a
        step's motion is measured from. A zero taken mid-motion (the previous tilt still coming
        back, a late start) or tilted offsets every angle of the step."""
        s = self.s
        _, ref = self._reference()
        if max(abs(ref[0]), abs(ref[1])) > s.level_rad:
            return False
        for series in (self._imu, self._vicon) if self._vicon else (self._imu,):
            if not series or series[0][0] > t_s - s.still_s:
                return False                      # not watched for still_s yet
            last = series[-1]
            for sample in reversed(series):
                if sample[0] < t_s - s.still_s:
                    break
                if max(abs(_wrap(sample[1 + i] - last[1 + i])) for i in range(3)) > s.still_rad:
                    return False
        return True

    def _sign_phase(self, t_s: float) -> None:
        s = self.s
        if self._step >= len(SIGN_STEPS):
            return
        name, axis, prompt = SIGN_STEPS[self._step]
        src, ref = self._reference()
        if ref is None or not self._imu or (self.mocap_object is not None and not self._vicon and t_s - self._t0 < 2.0):
            return                                # wait for data (and a moment for the Vicon stream)
        if self._step_t0 is None:
            if self._still_t0 is None:
                self._still_t0 = t_s
            if not self._still_and_level(t_s):
                waited = t_s - self._still_t0
                if waited > 1.0 and not self._still_hint:
                    self.prompts.append("hold the vehicle still and level")
                    self._still_hint = True
                if waited > s.step_timeout_s:
                    self.rows[name] = Row(name, False, f"the vehicle was never still and level (within "
                                          f"{math.degrees(s.still_rad):g} deg for {s.still_s:g} s, roll and pitch "
                                          f"within {math.degrees(s.level_rad):g} deg) within {s.step_timeout_s:g} s")
                    self._next_step()
                return
            self._step_t0 = t_s
            self._step_base = (tuple(ref), self._imu[-1][1:4], len(self._imu), len(self._vicon))
            self._step_phase = "wait"
            self.prompts.append(f"{name}: {prompt}")
            return
        base_ref = self._step_base[0]
        d_ref = [_wrap(ref[i] - base_ref[i]) for i in range(3)]
        if self._step_phase == "wait":
            if max(abs(v) for v in d_ref) >= s.tilt_min_rad:
                self._step_phase = "back"
            elif t_s - self._step_t0 > s.step_timeout_s:
                self.rows[name] = Row(name, False, f"no tilt beyond {math.degrees(s.tilt_min_rad):.0f} deg "
                                      f"within {s.step_timeout_s:g} s")
                self._next_step()
        elif max(abs(v) for v in d_ref) <= s.level_rad or t_s - self._step_t0 > 2 * s.step_timeout_s:
            self._judge(name, axis, src)
            self._next_step()

    def _next_step(self) -> None:
        self._step += 1
        self._step_t0 = None
        self._still_t0 = None
        self._still_hint = False

    @staticmethod
    def _peaks(samples, base) -> tuple[list[float], list[int]]:
        """Per axis, the signed angle from `base` farthest from it over `samples` (rows of t,
        roll, pitch, yaw, ...) and the row it is in."""
        d = np.array([[_wrap(row[1 + i] - base[i]) for i in range(3)] for row in samples])
        at = np.argmax(np.abs(d), axis=0)
        return [float(d[at[i], i]) for i in range(3)], [int(k) for k in at]

    def _judge(self, name: str, axis: int, src: str) -> None:
        """The verdict on a motion that is over (back to level). The IMU and the reference
        are compared at their peaks, not at one instant: the two streams reach the ground
        computer with different delays (the serial link and the Vicon network, a busy host),
        and at a hand's 40 deg/s a 0.1 s difference is 4 deg; the held peak is the same in both."""
        s = self.s
        base_ref, base_imu, k0, v0 = self._step_base
        d_imu, at_imu = self._peaks(self._imu[k0:], base_imu)
        d_ref = self._peaks(self._vicon[v0:], base_ref)[0] if src == "Vicon" else d_imu
        # the gyro's integral from the step's start to the IMU's peak (trapezoid over the HLP's
        # own timestamps: frames read in one batch arrive with one arrival time)
        samples = self._imu[max(k0 - 1, 0):k0 + at_imu[axis] + 1]
        gyro = [0.0, 0.0, 0.0]
        for a, b in zip(samples, samples[1:]):
            dt = b[7] - a[7]
            if not 0.0 < dt < 0.5:            # a clock jump of the HLP (timesync reset): skip it
                continue
            for i in range(3):
                gyro[i] += 0.5 * (a[4 + i] + b[4 + i]) * dt
        moved = int(np.argmax(np.abs(d_ref)))
        deg = [math.degrees(v) for v in d_ref]
        want = _AXES[axis]
        if src == "Vicon":
            if moved != axis or d_ref[axis] < 0:
                self.rows[name] = Row(name, False, f"Vicon saw {_AXES[moved]} {deg[moved]:+.0f} deg, asked +{want}: "
                                      "repeat the motion as prompted")
                return
            imu_moved = int(np.argmax(np.abs(d_imu)))
            if imu_moved != axis:
                self.rows[name] = Row(name, False, f"Vicon {want} {deg[axis]:+.0f} deg but the IMU moved "
                                      f"{_AXES[imu_moved]} {math.degrees(d_imu[imu_moved]):+.0f} deg: "
                                      f"IMU axes swapped ({want}/{_AXES[imu_moved]})")
                return
            if abs(d_imu[axis] - d_ref[axis]) > s.vicon_agree_rad:
                self.rows[name] = Row(name, False, f"Vicon {want} {deg[axis]:+.1f} deg, IMU {math.degrees(d_imu[axis]):+.1f} deg"
                                      + (": sign reversed" if d_imu[axis] * d_ref[axis] < 0 else ""))
                return
        else:
            if moved != axis:
                self.rows[name] = Row(name, False, f"asked +{want}, the IMU shows {_AXES[moved]} {deg[moved]:+.0f} deg: "
                                      f"IMU axes swapped ({want}/{_AXES[moved]}), or the vehicle was moved the wrong way")
                return
            if d_ref[axis] < 0:
                self.rows[name] = Row(name, False, f"asked +{want}, the IMU shows {want} {deg[axis]:+.0f} deg: "
                                      "sign reversed, or the vehicle was moved the wrong way")
                return
        if gyro[axis] * d_imu[axis] <= 0 or abs(gyro[axis]) < 0.5 * abs(d_imu[axis]):
            self.rows[name] = Row(name, False, f"{want} {math.degrees(d_imu[axis]):+.0f} deg but the gyro "
                                  f"{_RATE[axis]} integrates to {math.degrees(gyro[axis]):+.0f} deg: gyro sign or scale wrong")
            return
        extra = f", Vicon {deg[axis]:+.1f} deg" if src == "Vicon" else ""
        self.rows[name] = Row(name, True, f"IMU {want} {math.degrees(d_imu[axis]):+.1f} deg, gyro "
                              f"{_RATE[axis]} {math.degrees(gyro[axis]):+.1f} deg{extra}")

    def _finish(self) -> None:
        if self.s.signs:
            for name, _, _ in SIGN_STEPS:
                self.rows.setdefault(name, Row(name, False, "not run"))
        self.done = True

    @property
    def in_sign_test(self) -> bool:
        return self.s.signs and self._step_t0 is not None and self._step < len(SIGN_STEPS)

    def live_line(self) -> str | None:
        """What the operator sees while tilting: the IMU's roll, pitch, yaw and rates against
        the asked sign, the Vicon pose beside them."""
        if not self._imu:
            return None
        _, r, p, y, wp, wq, wr, _ = self._imu[-1]
        d = math.degrees
        want = f"asked +{_AXES[SIGN_STEPS[self._step][1]]}" if self._step < len(SIGN_STEPS) else ""
        line = (f"IMU roll {d(r):+6.1f} pitch {d(p):+6.1f} yaw {d(y):+7.1f} deg, "
                f"p {d(wp):+6.1f} q {d(wq):+6.1f} r {d(wr):+6.1f} deg/s")
        if self._vicon:
            _, vr, vp, vy = self._vicon[-1]
            line += f" | Vicon roll {d(vr):+6.1f} pitch {d(vp):+6.1f} yaw {d(vy):+7.1f} deg"
        return f"{line}  ({want})" if want else line

    # -- the result ----------------------------------------------------------------------
    @property
    def passed(self) -> bool:
        return self.done and all(r.ok for r in self.rows.values())

    def table(self) -> str:
        order = [r for r in self.rows.values() if not r.name.startswith("IMU ")]
        rows = order + [r for r in self.rows.values() if r.name.startswith("IMU ")]
        w = max([len(r.name) for r in rows] + [5])
        lines = [f"{'check':<{w}}  result  detail", f"{'-' * w}  ------  ------"]
        lines += [f"{r.name:<{w}}  {'PASS' if r.ok else 'FAIL':<6}  {r.detail}" for r in rows]
        lines.append(f"bench check: {'PASS' if self.passed else 'FAIL'} "
                     f"({sum(not r.ok for r in rows)} of {len(rows)} checks failed)")
        return "\n".join(lines)


def run_bench(vehicle_url: str, mocap_url: str | None, mocap_object: str | None,
              settings: BenchSettings = BenchSettings(), *, out=print, timeout_s: float | None = None) -> int:
    """The driver: the real transports, the wall clock. 0 when every check passed, 1 else."""
    import selectors
    import time

    from onboard.links.transport import open_transport
    from onboard.process import MocapSocket

    link = open_transport(vehicle_url)
    mocap = MocapSocket(mocap_url) if mocap_url else None
    check = BenchCheck(settings, mocap_object if mocap is not None else None)
    sel = selectors.DefaultSelector()
    sel.register(link.fileno(), selectors.EVENT_READ, "vehicle")
    if mocap is not None:
        sel.register(mocap.fileno(), selectors.EVENT_READ, "mocap")
    limit = timeout_s if timeout_s is not None else (
        settings.link_window_s + 10.0 + (3 * 2 * settings.step_timeout_s if settings.signs else 0.0))
    t0 = time.monotonic()
    out(f"bench check on {vehicle_url}" + (f", Vicon {mocap_url} object {mocap_object!r}" if mocap else "")
        + ": the motors are never started")
    shown = judged = 0
    next_tick = next_live = t0
    try:
        while not check.done and time.monotonic() - t0 < limit:
            for key, _ in sel.select(max(0.0, next_tick - time.monotonic())):
                t = time.monotonic() - t0
                if key.data == "vehicle":
                    data = link.read()
                    if data:
                        check.receive_vehicle(data, t)
                else:
                    for datagram in mocap.read_all():
                        check.receive_mocap(datagram, t)
            now = time.monotonic()
            if now >= next_tick:
                data = check.tick(now - t0)
                if data:
                    link.write(data)
                next_tick = now + 0.02
                for p in check.prompts[shown:]:
                    out(f">>> {p}")
                shown = len(check.prompts)
                for name in list(check.rows)[judged:]:
                    if name.startswith("IMU "):
                        r = check.rows[name]
                        out(f"    {name}: {'PASS' if r.ok else 'FAIL'} — {r.detail}")
                judged = len(check.rows)
                if check.in_sign_test and now >= next_live:
                    line = check.live_line()
                    if line:
                        out(f"    {line}")
                    next_live = now + 0.5
    finally:
        sel.close()
        link.close()
        if mocap is not None:
            mocap.close()
    if not check.done:
        check._finish()
        check.rows["bench check"] = Row("bench check", False, f"did not finish within {limit:g} s")
    out(check.table())
    return 0 if check.passed else 1
