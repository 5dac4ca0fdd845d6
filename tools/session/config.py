"""One run configuration: the facts every participant of a session must agree on, from one place.

The image says the control period, the controller, its outputs (with the DBC signals, LSBs and
units), the controlled fins and the design point; the vehicle file says the boat. Each image names
the vehicle file it was designed for by its sha256, so a run checks the two belong together and
refuses a mismatch in one line unless asked to run anyway. Nodes, the operator link and the
telemetry tap take their period, fins and outputs from here, never from defaults of their own.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from finhil.firmware_sim.image import Image, ImageError
from finhil.firmware_sim.image import load as load_image
from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import STATE_INDEX, Plant
from finhil.plant.vehicle import Vehicle, VehicleError
from finhil.plant.vehicle import find as find_vehicle
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.design.controllers import CONTROLLER_OUTPUTS
from finhil.tools.errors import UsageError

# Runs start at 600 m: deep enough for appendix-c's 511 m of net ascent (510.9 m: its summary's
# depth_excursion_m, the README's run sample) to stay below the surface (the plant has no free
# surface; the Depth signal's range is 0..1048 m).
START_DEPTH_M = 600.0


@dataclass(frozen=True)
class RunConfig:
    """An image and the vehicle it runs against (checked by hash unless `vehicle_checked` is
    False: the user asked to run a mismatch on purpose)."""

    image: Image
    image_path: Path
    vehicle: Vehicle
    vehicle_checked: bool = True
    start_depth_m: float = START_DEPTH_M
    # a campaign case's start (tools.campaign): the speed it is trimmed at (None: the image's)
    # and offsets (state name → SI) added to that trim
    start_speed_mps: float | None = None
    start_offsets: tuple[tuple[str, float], ...] = ()
    # the rudder of the starting turn (None: the image's design point); `finhil compare` starts
    # every controller, scheduled ones too, in the same trim
    start_rudder_rad: float | None = None

    @property
    def period_s(self) -> float:
        return self.image.period_s

    @property
    def rate_hz(self) -> int:
        return self.image.rate_hz

    @property
    def controller(self) -> str:
        return self.image.controller

    @property
    def outputs(self) -> tuple[str, ...]:
        """The controlled outputs, in the compensator's order (the image's)."""
        return self.image.output_names

    def periods(self, duration_s: float) -> int:
        """Control periods in `duration_s` of simulated time (at least one)."""
        return max(1, round(duration_s / self.period_s))

    def start_trim(self) -> trim_mod.Trim:
        """The design point's trim (the image's speed, or `start_speed_mps`, and its rudder),
        at the starting depth, plus `start_offsets`."""
        dp = self.image.design_point
        speed = dp.speed_mps if self.start_speed_mps is None else self.start_speed_mps
        rudder = dp.trim_fins_rad["rudder"] if self.start_rudder_rad is None else (
            self.start_rudder_rad)
        t = trim_mod.at(Plant(self.vehicle), speed, rudder)
        state = t.state.copy()
        state[STATE_INDEX["z"]] = self.start_depth_m
        for name, offset in self.start_offsets:
            state[STATE_INDEX[name]] += offset
        return dataclasses.replace(t, state=state)


def check_vehicle(image: Image, vehicle: Vehicle, image_path: str | Path) -> None:
    """Refuse (UsageError, one line) a vehicle file that is not the one the image was designed
    for: its bytes' sha256 must be the image's."""
    if vehicle.sha256 != image.vehicle.sha256:
        raise UsageError(
            f"{image_path} was designed for vehicle {image.vehicle.name!r} (sha256 "
            f"{image.vehicle.sha256[:12]}…), not {vehicle.path} (sha256 {vehicle.sha256[:12]}…): "
            "design and build an image for it, or add --any-vehicle to run it anyway")


def design_vehicle(image: Image) -> Vehicle:
    """The vehicle file an image was designed for (`plant.vehicle.find`: its path, else the
    shipped vehicle of its name; the hash is checked by the caller)."""
    v = image.vehicle
    try:
        return find_vehicle(v.name, v.sha256, v.path)
    except VehicleError as exc:
        raise UsageError(f"{image.path}: {exc}; name its file with --vehicle") from None


def load_config(image_path: str | Path, vehicle: str | None = None, *,
                any_vehicle: bool = False, controller: str | None = None) -> RunConfig:
    """The run configuration of an image file and a vehicle (name or path; default: the one the
    image was designed for). `controller`: the controller the caller expects, refused in one line
    when the image is another's. `any_vehicle`: run a vehicle the image was not designed for."""
    try:
        img = load_image(image_path)
    except ImageError as exc:
        raise UsageError(str(exc)) from None
    if controller is not None and img.controller != controller:
        raise UsageError(f"{image_path} is a {img.controller} image, not {controller}")
    if img.controller in CONTROLLER_OUTPUTS and CONTROLLER_OUTPUTS[img.controller] != (
            img.output_names):
        raise UsageError(f"{image_path}: a {img.controller} image must control "
                         f"{CONTROLLER_OUTPUTS[img.controller]}, not {img.output_names}")
    v = load_vehicle(vehicle) if vehicle is not None else design_vehicle(img)
    if not any_vehicle:
        check_vehicle(img, v, image_path)
    return RunConfig(image=img, image_path=Path(image_path), vehicle=v,
                     vehicle_checked=not any_vehicle or v.sha256 == img.vehicle.sha256)
