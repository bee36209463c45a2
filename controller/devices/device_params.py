"""The rig's device parameter file: link, timeouts, calibration, limits (TOML, validated).

The shipped default is ``controller/data/device.toml``; a rig's own copy is passed with
``--device-params FILE``. Calibration lives here, never in code: regulator volts per MPa and
offset, potentiometer volts per radian and offsets, the calibrated angle ranges. Errors name the
field and the reason (:class:`DeviceParamsError`, one line).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, model_validator

from controller.data import packaged_text
from controller.model.facts import flatten_validation_error

DEFAULT_DEVICE_PARAMS_FILE = "device.toml"
DEFAULT_PORT = 47100

# Strict types, as in the orthosis parameter file: ``true`` is not a number and ``1`` is not a
# boolean (an integer is still a number: ``offset_v = 2`` is 2.0).
Positive = Annotated[float, Strict(), Field(gt=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Strict(), Field(allow_inf_nan=False)]


class DeviceParamsError(ValueError):
    """A device parameter file that cannot describe a rig (field and reason named)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def parse_address(text: str, default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """``host:port`` (or ``host``, or ``:port``) -> (host, port); ValueError with one line."""
    text = str(text).strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = text, str(default_port)
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"address '{text}': port '{port_text}' is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"address '{text}': port {port} is outside 0..65535")
    return host, port


class Link(_Strict):
    address: Annotated[str, Strict()] = f"127.0.0.1:{DEFAULT_PORT}"
    command_timeout_s: Annotated[float, Strict(), Field(gt=0.0, le=1.0)] = 0.1
    state_timeout_s: Annotated[float, Strict(), Field(gt=0.0, le=1.0)] = 0.05
    state_period_s: Annotated[float, Strict(), Field(ge=0.0002, le=0.02)] = 0.002
    max_bad_datagrams: Annotated[int, Strict(), Field(ge=1, le=1000)] = 10
    open_timeout_s: Annotated[float, Strict(), Field(gt=0.0, le=30.0)] = 2.0

    @model_validator(mode="after")
    def _check(self) -> "Link":
        parse_address(self.address)
        if self.state_period_s * 3 > self.state_timeout_s:
            raise ValueError(f"state_timeout_s ({self.state_timeout_s} s) must cover at least three state periods "
                             f"(state_period_s = {self.state_period_s} s)")
        return self

    @property
    def host_port(self) -> tuple[str, int]:
        return parse_address(self.address)


def _interval(name: str, value: tuple[float, float]) -> None:
    if not value[0] < value[1]:
        raise ValueError(f"{name} must be [low, high] with low < high, got {list(value)}")


class Regulators(_Strict):
    volts_per_mpa: Positive = 10.0 / 0.9
    offset_v: Finite = 0.0
    output_range_v: tuple[Finite, Finite] = (0.0, 10.0)
    dac_bits: Annotated[int, Strict(), Field(ge=8, le=24)] = 16
    pressure_limit_mpa: Annotated[float, Strict(), Field(gt=0.0, le=1.0)] = 0.5
    measures_pressure: Annotated[bool, Strict()] = True

    @model_validator(mode="after")
    def _check(self) -> "Regulators":
        _interval("output_range_v", self.output_range_v)
        top = self.offset_v + self.volts_per_mpa * self.pressure_limit_mpa
        if not (self.output_range_v[0] <= self.offset_v and top <= self.output_range_v[1] + 1e-9):
            raise ValueError(f"0 .. pressure_limit_mpa ({self.pressure_limit_mpa} MPa) needs {self.offset_v:.3f} .. "
                             f"{top:.3f} V, beyond output_range_v {list(self.output_range_v)}")
        return self

    def volts(self, pressure_mpa: float) -> float:
        """The analog output for a set-point, quantized to the DAC and kept in its range."""
        lo, hi = self.output_range_v
        v = min(max(self.offset_v + self.volts_per_mpa * pressure_mpa, lo), hi)
        step = (hi - lo) / ((1 << self.dac_bits) - 1)
        return lo + round((v - lo) / step) * step

    def mpa(self, volts: float) -> float:
        return (volts - self.offset_v) / self.volts_per_mpa


class Potentiometer(_Strict):
    volts_per_rad: Annotated[float, Strict(), Field(allow_inf_nan=False)]
    offset_v: Finite
    calibrated_range_rad: tuple[Finite, Finite]

    @model_validator(mode="after")
    def _check(self) -> "Potentiometer":
        if self.volts_per_rad == 0.0:
            raise ValueError("volts_per_rad must not be 0")
        _interval("calibrated_range_rad", self.calibrated_range_rad)
        return self

    def volts(self, angle_rad: float) -> float:
        return self.offset_v + self.volts_per_rad * angle_rad

    def rad(self, volts: float) -> float:
        return (volts - self.offset_v) / self.volts_per_rad


class Potentiometers(_Strict):
    adc_range_v: tuple[Finite, Finite] = (0.0, 10.0)
    adc_bits: Annotated[int, Strict(), Field(ge=8, le=24)] = 16
    hip: Potentiometer
    knee: Potentiometer

    @model_validator(mode="after")
    def _check(self) -> "Potentiometers":
        _interval("adc_range_v", self.adc_range_v)
        lo, hi = self.adc_range_v
        for name in ("hip", "knee"):
            pot = getattr(self, name)
            ends = sorted(pot.volts(a) for a in pot.calibrated_range_rad)
            if ends[0] < lo or ends[1] > hi:
                raise ValueError(f"{name}: calibrated_range_rad {list(pot.calibrated_range_rad)} reads "
                                 f"{ends[0]:.3f} .. {ends[1]:.3f} V, beyond adc_range_v {list(self.adc_range_v)}")
        return self

    def sample(self, name: str, angle_rad: float) -> tuple[float, bool]:
        """What the ADC reads for an angle, back in radians: (angle_rad, in the ADC's range)."""
        pot = getattr(self, name)
        lo, hi = self.adc_range_v
        v = pot.volts(angle_rad)
        ok = lo <= v <= hi if math.isfinite(v) else False
        v = min(max(v, lo), hi) if math.isfinite(v) else lo
        step = (hi - lo) / ((1 << self.adc_bits) - 1)
        return pot.rad(lo + round((v - lo) / step) * step), ok


class SensorSupervision(_Strict):
    stuck_sensor_s: Annotated[float | None, Strict(), Field(gt=0.0, le=60.0)] = 0.3
    stuck_command_mpa: Annotated[float, Strict(), Field(gt=0.0, le=1.0)] = 0.05
    # before a session (vented): the leg rests when each joint stays within rest_spread_rad over
    # the last rest_window_s (about half the hanging leg's swing period; above the sensors' noise)
    rest_window_s: Annotated[float, Strict(), Field(gt=0.0, le=10.0)] = 0.75
    rest_spread_rad: Annotated[float, Strict(), Field(gt=0.0, le=0.5)] = 0.02


class DeviceParams(_Strict):
    schema_version: Annotated[int, Strict()] = 1
    link: Link = Link()
    regulators: Regulators = Regulators()
    potentiometers: Potentiometers
    supervision: SensorSupervision = SensorSupervision()

    @model_validator(mode="after")
    def _version(self) -> "DeviceParams":
        if self.schema_version != 1:
            raise ValueError(f"schema_version {self.schema_version} is not supported (this software reads 1)")
        return self

    @property
    def sensor_range_rad(self) -> tuple[tuple[float, float], tuple[float, float]]:
        return (tuple(self.potentiometers.hip.calibrated_range_rad), tuple(self.potentiometers.knee.calibrated_range_rad))


def device_params_from_toml(text: str, source: str = "<text>") -> DeviceParams:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise DeviceParamsError(f"device parameter file {source} is not valid TOML: {error}") from None
    try:
        return DeviceParams.model_validate(data)
    except ValidationError as error:
        raise DeviceParamsError(f"invalid device parameters in {source}: "
                                + "; ".join(flatten_validation_error(error))) from None


def default_device_params_text() -> str:
    return packaged_text(DEFAULT_DEVICE_PARAMS_FILE)


def load_device_params(path: str | Path | None = None) -> DeviceParams:
    """The device parameter file at ``path`` (None: the shipped default), validated."""
    if path is None:
        return device_params_from_toml(default_device_params_text(), "built-in device defaults")
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise DeviceParamsError(f"cannot read device parameter file {path}: {error.strerror or error}") from None
    return device_params_from_toml(text, str(path))
