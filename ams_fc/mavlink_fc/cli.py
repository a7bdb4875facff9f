"""`ams-fc`'s entry point: options, firmware, warm-up, then the process."""

from __future__ import annotations

import dataclasses
import sys

from ams_common.realtime import freeze_heap, request_fifo_priority
from ams_fc.boot import BootBeacon
from ams_fc.mavlink_fc.options import parse_args
from ams_fc.mavlink_fc.process import FcProcess
from ams_fc.mavlink_fc.setup import build_firmware
from ams_fc.warmup import warm_up
from mavlink_bridge.transport import fast_crc_active

__all__ = ["main"]


def main(argv: list[str] | None = None, beacon: BootBeacon | None = None) -> int:
    """``beacon``: the boot beacon :mod:`ams_fc.boot` started on this process's ports (the
    ``ams-fc`` script); it serves them until the firmware is warm, then hands them over."""
    try:
        options = parse_args(argv)
        firmware = build_firmware(options)
        FcProcess.check(options)
    except (ValueError, SystemExit) as err:  # bad input (argparse exits 2 itself)
        if beacon is not None:
            beacon.stop()
        if isinstance(err, SystemExit):
            raise
        print(f"ams-fc: error: {err}", file=sys.stderr)
        return 2
    if not fast_crc_active():
        print("ams-fc: warning: pymavlink's C CRC (fastcrc) is missing", file=sys.stderr)
    if options.realtime:
        print(f"ams-fc: {request_fifo_priority()}", file=sys.stderr, flush=True)
    if beacon is not None:
        beacon.phase = "warming up"
    try:  # before serving: a real-time plant must not meet the kernels' first-call stall
        spent = warm_up(firmware.vehicle, firmware.params.config, firmware.external_state)
        print(f"ams-fc: warm-up {spent:.2f} s", file=sys.stderr, flush=True)
    except RuntimeError as err:  # parameters the synthetic hover cannot arm with
        print(f"ams-fc: warm-up skipped: {err}", file=sys.stderr, flush=True)
    if beacon is not None:  # the same ports (a free local port as the beacon got it)
        summary = beacon.stop()
        options = dataclasses.replace(options, ground=summary.ground)
        print(summary.line(), file=sys.stderr, flush=True)
    try:
        process = FcProcess(options, firmware)
    except ValueError as err:
        print(f"ams-fc: error: {err}", file=sys.stderr)
        return 2
    freeze_heap()  # the start-up's objects out of the collector's reach (no 40 ms pauses)
    return process.run()


if __name__ == "__main__":
    raise SystemExit(main())


if __name__ == "__main__":
    raise SystemExit(main())
