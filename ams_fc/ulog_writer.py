"""The firmware's ULog flight log (``ams-fc --ulog``): what is logged, and the file.

:class:`UlogWriter` owns the file. The header and the definitions section (information,
every format, the initial parameters, every subscription) are written and flushed when it
opens, so even a file cut right after contains a valid, empty log. Records are buffered
and written at least every ``flush_interval_s`` of wall time and every
``max_buffered_us`` of log time, each batch followed by a sync marker: a SIGKILL loses at
most the unflushed batch, and pyulog reads a file cut anywhere up to its last whole
message. A write that fails (a full disk) drops its batch and is recorded as a ULog
dropout of the batch's duration once writing works again; the flight goes on.

:class:`FirmwareUlog` feeds it: every publication of the firmware's topics (through
``Topic.on_publish``, at the tasks' own rates; formats in :mod:`ams_fc.ulog_topics`), the
adaptive laws' estimates with the outputs they produced, the commander's state when it
changes, parameter changes, every STATUSTEXT as a ULog log message, and the plant link's
latency. The log's time axis is the firmware clock (µs); after a firmware restart to an
earlier time (a simulation reset) it continues from the last logged instant instead, so
that time stamps in one file never go back.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path

from ams_fc import ulog
from ams_fc import ulog_topics as ut
from ams_fc.control.adaptive import AdaptiveAttitudeController, AdaptivePositionController
from ams_fc.firmware import Firmware
from ams_fc.params import ParameterStore

__all__ = ["FirmwareUlog", "UlogWriter"]


class UlogWriter:
    """A ULog file of fixed formats; see the module docstring for the flush policy."""

    def __init__(
        self,
        path: str | Path,
        formats: Sequence[ulog.UlogFormat],
        *,
        info: dict[str, str | int | float],
        parameters: dict[str, int | float],
        start_us: int = 0,
        flush_interval_s: float = 0.5,
        max_buffered_us: int = 500_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._ids = {fmt.name: i for i, fmt in enumerate(formats)}
        self._flush_interval_s = flush_interval_s
        self._max_buffered_us = max_buffered_us
        self._clock = clock
        self.time_offset_us = 0
        self.last_us = start_us
        self.records = 0
        self.dropouts = 0  # batches lost to failed writes
        self._dropped_us = 0  # log time lost and not yet recorded as a dropout
        self._buffer = bytearray()
        self._buffer_t0: int | None = None
        self._last_flush = clock()
        head = bytearray(ulog.file_header(start_us) + ulog.flag_bits())
        for key, value in info.items():
            head += ulog.info(key, value)
        for fmt in formats:
            head += ulog.format_definition(fmt)
        for name, value in parameters.items():
            head += ulog.parameter(name, value)
        for i, fmt in enumerate(formats):
            head += ulog.add_logged(i, fmt)
        self._file = open(path, "wb", buffering=0)  # noqa: SIM115 (closed by close())
        try:
            self._write(head)
        except OSError:
            self._file.close()
            raise

    # -- records ---------------------------------------------------------------------------
    def _stamp(self, t_us: int) -> int:
        t = t_us + self.time_offset_us
        if self._buffer_t0 is None:
            self._buffer_t0 = t
        self.last_us = max(self.last_us, t)
        return t

    def record(self, fmt: ulog.UlogFormat, values: list) -> None:
        """One data message; ``values[0]`` is the firmware time (µs), then the fields."""
        values[0] = self._stamp(values[0])
        self._buffer += ulog.data(self._ids[fmt.name], fmt.pack(values))
        self.records += 1

    def log(self, severity: int, t_us: int, text: str) -> None:
        self._buffer += ulog.logging(severity, self._stamp(t_us), text)

    def parameter(self, name: str, value: int | float) -> None:
        """A parameter change (pyulog stamps it with the last data message's time)."""
        self._buffer += ulog.parameter(name, value)

    def rebase(self, t_us: int) -> None:
        """The firmware clock restarts at ``t_us``: keep the log's time axis monotonic."""
        if t_us + self.time_offset_us < self.last_us:
            self.time_offset_us = self.last_us - t_us

    # -- the file --------------------------------------------------------------------------
    def maybe_flush(self) -> None:
        """Flush if the batch is old in wall time or long in log time."""
        if not self._buffer:
            return
        t0 = self._buffer_t0 if self._buffer_t0 is not None else self.last_us
        due = self._clock() - self._last_flush >= self._flush_interval_s
        if due or self.last_us - t0 >= self._max_buffered_us:
            self.flush()

    def flush(self) -> None:
        batch, self._buffer = self._buffer, bytearray()
        t0 = self._buffer_t0 if self._buffer_t0 is not None else self.last_us
        self._buffer_t0 = None
        self._last_flush = self._clock()
        if not batch:
            return
        if self._dropped_us:
            batch[:0] = ulog.dropout(round(self._dropped_us / 1000))
        try:
            self._write(batch + ulog.sync())
            self._dropped_us = 0
        except OSError:
            self.dropouts += 1
            self._dropped_us += max(self.last_us - t0, 1000)

    def _write(self, data: bytes | bytearray) -> None:
        view = memoryview(data)
        while view:
            n = self._file.write(view)
            view = view[n:]

    def close(self) -> None:
        if self._file.closed:
            return
        self.flush()
        self._file.close()


def _parameter_values(store: ParameterStore) -> dict[str, int | float]:
    """The parameters as ULog has them: INT32 (ints, booleans, enum indices) or FLOAT."""
    return {
        name: int(store.get(name)) if spec.kind != "float" else float(store.get(name))
        for name, spec in store.specs.items()
    }


class FirmwareUlog:
    """The firmware's flight log; :meth:`attach` after every firmware (re)build."""

    def __init__(self, path: str | Path, fw: Firmware) -> None:
        self.fw = fw
        self._params = _parameter_values(fw.params)
        self._param_generation = fw.params.generation
        try:
            version = metadata.version("ams")
        except metadata.PackageNotFoundError:
            version = "unknown"
        info: dict[str, str | int | float] = {
            "sys_name": "ams_fc",
            "ver_hw": "SITL",
            "ver_sw": version,
            "sys_os_name": "Python",
        }
        self.writer = UlogWriter(
            path,
            ut.FORMATS,
            info=info,
            parameters=self._params,
            start_us=fw.scheduler.now_us,
        )
        self._commander: tuple | None = None
        self.attach()

    def attach(self) -> None:
        """Subscribe to the topics of the firmware as built now (a rebuild makes new ones)."""
        fw, w = self.fw, self.writer
        w.rebase(fw.scheduler.now_us)
        pos, att = fw.position_controller, fw.attitude_controller
        mrac = pos.mrac if isinstance(pos, AdaptivePositionController) else None
        law = att.law if isinstance(att, AdaptiveAttitudeController) else None

        def vehicle_state(s):
            for fmt, values in ut.vehicle_state_records(s):
                w.record(fmt, values)

        def trajectory_setpoint(sp):
            # Logged at the clock it is published at, carried there along its derivatives —
            # what is flown from this instant. A stamped offboard setpoint keeps its older
            # time (docs/fc_process.md), and ULog wants each topic's stamps in order.
            for fmt, values in ut.trajectory_setpoint_records(sp.at(fw.scheduler.now_us)):
                w.record(fmt, values)

        def attitude_setpoint(a):
            w.record(ut.ATTITUDE_SETPOINT, ut.attitude_setpoint_record(a))
            if mrac is not None:  # the estimates this command was computed with
                w.record(
                    ut.MRAC_ESTIMATES,
                    ut.mrac_estimates_record(a.t_us, mrac.K_x_hat, mrac.K_r_hat, mrac.D_hat),
                )

        def wrench_setpoint(u):
            w.record(ut.WRENCH_SETPOINT, ut.wrench_setpoint_record(u))
            if law is not None:
                w.record(
                    ut.INNER_ESTIMATES, ut.inner_estimates_record(u.t_us, law.theta_hat, law.d_hat)
                )

        topics = fw.topics
        topics.vehicle_state.on_publish = vehicle_state
        topics.trajectory_setpoint.on_publish = trajectory_setpoint
        topics.attitude_setpoint.on_publish = attitude_setpoint
        topics.wrench_setpoint.on_publish = wrench_setpoint
        topics.actuator_outputs.on_publish = lambda o: w.record(
            ut.ACTUATOR_OUTPUTS, ut.actuator_outputs_record(o)
        )
        self._commander = None  # log the state of the new commander at once

    def sample(self) -> None:
        """After each step: the commander's state if it changed, parameter changes."""
        fw = self.fw
        c = fw.commander
        state = (c.armed, c.mode.px4_custom_mode, c.failsafe is not None, c.on_ground)
        if state != self._commander:
            self._commander = state
            self.writer.record(ut.COMMANDER, [fw.scheduler.now_us, *state])
        if fw.params.generation != self._param_generation:
            self._param_generation = fw.params.generation
            for name, value in _parameter_values(fw.params).items():
                if value != self._params[name]:
                    self._params[name] = value
                    self.writer.parameter(name, value)

    def statustext(self, text: str, severity: int) -> None:
        self.writer.log(severity, self.fw.scheduler.now_us, text)

    def plant_latency(self, t_us: int, p50_us: float, p99_us: float, samples: int) -> None:
        self.writer.record(ut.PLANT_LINK, [t_us, p50_us, p99_us, samples])

    def maybe_flush(self) -> None:
        self.writer.maybe_flush()

    def close(self) -> None:
        self.writer.close()
