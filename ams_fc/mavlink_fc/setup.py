"""The firmware the options describe: the vehicle file, the mass error, the parameter file
and the controller, each checked with an error that names the option."""

from __future__ import annotations

import tomllib
from pathlib import Path

from ams_common.typed_config import from_mapping
from ams_common.vehicle import VehicleParams
from ams_fc.firmware import Firmware, FirmwareConfig
from ams_fc.mavlink_fc.options import Options
from ams_fc.params import load_param_file

__all__ = ["build_firmware", "load_vehicle"]


def load_vehicle(path: Path) -> VehicleParams:
    """The vehicle of a TOML file: its ``[vehicle]`` table, or the file itself.

    Fields left out keep their defaults (Table I of the paper), so a file may say only
    what differs; unknown keys and wrong types are errors naming the field.
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"--vehicle-config {path}: {err}") from None
    table = data.get("vehicle", data)
    try:
        return from_mapping(VehicleParams, table, path="vehicle", partial=True)
    except ValueError as err:
        raise ValueError(f"--vehicle-config {path}: {err}") from None


def _param_name(fw: Firmware, path: tuple[str, ...]) -> str:
    return next(name for name, spec in fw.params.specs.items() if spec.path == path)


def build_firmware(options: Options) -> Firmware:
    """The firmware the options describe; ``ValueError`` names what is wrong."""
    vehicle = (
        VehicleParams() if options.vehicle_config is None else load_vehicle(options.vehicle_config)
    )
    try:
        nominal = vehicle.with_mass_error(options.mass_error)
    except ValueError as err:
        raise ValueError(f"--mass-error: {err}") from None
    fw = Firmware(nominal, FirmwareConfig())
    if options.param_file is not None:
        try:
            load_param_file(fw.params, options.param_file)
        except ValueError as err:
            raise ValueError(f"--param-file {err}") from None
    if options.controller is not None:
        name = _param_name(fw, ("system", "controller"))
        fw.params.set(name, fw.params.specs[name].choices.index(options.controller))
    if fw.params.config.system.output != "rotors":
        raise ValueError(
            f"{_param_name(fw, ('system', 'output'))}: the MAVLink plant link carries rotor "
            "speeds (HIL_ACTUATOR_CONTROLS); wrench output needs the in-process runner"
        )
    fw.reset(0)
    for name, start_us in options.task_faults:
        try:
            fw.inject_task_fault(name, start_us)
        except ValueError as err:
            raise ValueError(f"--task-fault {err}") from None
    return fw
