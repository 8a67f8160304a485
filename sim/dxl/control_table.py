"""The X-series control table (XM430-W350, model 1020; XL430-W250, model 1060).

Addresses, sizes, access, defaults and ranges follow the ROBOTIS e-Manual for the two models
(see /work/shared/docs/hardware-notes.md). EEPROM items (addresses 0-63) are writable only with
the torque off. Items marked `live` are computed from the servo at read time; Indirect Address and
Indirect Data (168-251, 578-661) are listed here and resolved by `sim.dxl.device`. Addresses not in the
table read as 0 inside the table and are refused for writing (access error).
"""

from __future__ import annotations

from dataclasses import dataclass

EEPROM_END = 64
TABLE_SIZE = 662  # up to Indirect Data 56 (661)
# Indirect Address 1-28 at 168-223 point Indirect Data 1-28 at 224-251; 29-56 at 578-633 point
# Indirect Data 29-56 at 634-661 (e-Manual, XM430-W350 / XL430-W250 control table).
INDIRECT_BLOCKS = ((168, 224), (578, 634))
INDIRECT_PER_BLOCK = 28
INDIRECT_TARGETS = (64, 661)

# Unit conversions (e-Manual): velocity 0.229 rpm, profile acceleration 214.577 rev/min^2,
# current 2.69 mA (XM430), voltage 0.1 V, return delay 2 us.
VELOCITY_UNIT_DEG_S = 0.229 * 360.0 / 60.0
ACCEL_UNIT_DEG_S2 = 214.577 * 360.0 / 3600.0
CURRENT_UNIT_A = 2.69e-3
RETURN_DELAY_UNIT_S = 2e-6
BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000,
              7: 4_500_000}


def indirect_slot(addr: int) -> int | None:
    """The address of the Indirect Address that an Indirect Data address `addr` uses (None otherwise)."""
    for address0, data0 in INDIRECT_BLOCKS:
        if data0 <= addr < data0 + INDIRECT_PER_BLOCK:
            return address0 + 2 * (addr - data0)
    return None


def _indirect_items() -> list[Item]:
    items = []
    for block, (address0, data0) in enumerate(INDIRECT_BLOCKS):
        for k in range(INDIRECT_PER_BLOCK):
            n = block * INDIRECT_PER_BLOCK + k + 1
            lo, hi = INDIRECT_TARGETS
            items.append(Item(f"indirect_address_{n}", address0 + 2 * k, 2, "RW", data0 + k, lo, hi))
            items.append(Item(f"indirect_data_{n}", data0 + k, 1, "RW", 0, 0, 255))
    return items


@dataclass(frozen=True)
class Item:
    """One control-table item: address, size in bytes, access "R"/"RW", default, value range."""

    name: str
    addr: int
    size: int
    access: str
    default: int = 0
    lo: int = 0
    hi: int = 0
    signed: bool = False
    live: bool = False
    choices: tuple[int, ...] = ()

    @property
    def eeprom(self) -> bool:
        """True for addresses 0-63 (writable only with the torque off)."""
        return self.addr < EEPROM_END

    def valid(self, value: int) -> bool:
        """Whether `value` lies in the item's data range."""
        if self.choices:
            return value in self.choices
        return self.lo <= value <= self.hi

    def encode(self, value: int) -> bytes:
        """Little-endian bytes of a value (two's complement for signed items)."""
        return int(value).to_bytes(self.size, "little", signed=self.signed or value < 0)

    def decode(self, data: bytes) -> int:
        """The value of `size` little-endian bytes."""
        return int.from_bytes(data, "little", signed=self.signed)


@dataclass(frozen=True)
class Model:
    """A servo model: number, name and its control table."""

    number: int
    name: str
    items: tuple[Item, ...]

    def by_name(self, name: str) -> Item:
        """The item called `name`."""
        for item in self.items:
            if item.name == name:
                return item
        raise KeyError(name)

    def item_at(self) -> list[Item | None]:
        """For every address, the item covering it (None in gaps)."""
        table: list[Item | None] = [None] * TABLE_SIZE
        for item in self.items:
            for a in range(item.addr, item.addr + item.size):
                table[a] = item
        return table


def _x_series(number: int, name: str, xm: bool) -> Model:
    pos = 1_048_575
    items = [
        Item("model_number", 0, 2, "R", number, 0, 65535),
        Item("model_information", 2, 4, "R", 0, 0, 2**32 - 1),
        Item("firmware_version", 6, 1, "R", 48, 0, 255),
        Item("id", 7, 1, "RW", 1, 0, 252),
        Item("baud_rate", 8, 1, "RW", 1, 0, 7),
        Item("return_delay_time", 9, 1, "RW", 250, 0, 254),
        Item("drive_mode", 10, 1, "RW", 0, 0, 13),
        Item("operating_mode", 11, 1, "RW", 3, choices=(0, 1, 3, 4, 5, 16) if xm else (1, 3, 4, 16)),
        Item("secondary_id", 12, 1, "RW", 255, 0, 255),
        Item("protocol_type", 13, 1, "RW", 2, choices=(1, 2)),
        Item("homing_offset", 20, 4, "RW", 0, -1_044_479, 1_044_479, signed=True),
        Item("moving_threshold", 24, 4, "RW", 10, 0, 1023),
        Item("temperature_limit", 31, 1, "RW", 80 if xm else 72, 0, 100),
        Item("max_voltage_limit", 32, 2, "RW", 160 if xm else 140, 95 if xm else 60, 160 if xm else 140),
        Item("min_voltage_limit", 34, 2, "RW", 95 if xm else 60, 95 if xm else 60, 160 if xm else 140),
        Item("pwm_limit", 36, 2, "RW", 885, 0, 885),
        Item("velocity_limit", 44, 4, "RW", 200 if xm else 265, 0, 1023),
        Item("max_position_limit", 48, 4, "RW", 4095, 0, 4095),
        Item("min_position_limit", 52, 4, "RW", 0, 0, 4095),
        Item("startup_configuration", 60, 1, "RW", 0, 0, 3),
        Item("shutdown", 63, 1, "RW", 52, 0, 255),
        Item("torque_enable", 64, 1, "RW", 0, 0, 1),
        Item("led", 65, 1, "RW", 0, 0, 1),
        Item("status_return_level", 68, 1, "RW", 2, 0, 2),
        Item("registered_instruction", 69, 1, "R", 0, 0, 1, live=True),
        Item("hardware_error_status", 70, 1, "R", 0, 0, 255, live=True),
        Item("velocity_i_gain", 76, 2, "RW", 1920 if xm else 1000, 0, 16383),
        Item("velocity_p_gain", 78, 2, "RW", 100, 0, 16383),
        Item("position_d_gain", 80, 2, "RW", 0, 0, 16383),
        Item("position_i_gain", 82, 2, "RW", 0, 0, 16383),
        Item("position_p_gain", 84, 2, "RW", 800 if xm else 640, 0, 16383),
        Item("feedforward_2nd_gain", 88, 2, "RW", 0, 0, 16383),
        Item("feedforward_1st_gain", 90, 2, "RW", 0, 0, 16383),
        Item("bus_watchdog", 98, 1, "RW", 0, 0, 127),
        Item("goal_pwm", 100, 2, "RW", 0, -885, 885, signed=True),
        Item("goal_velocity", 104, 4, "RW", 0, -1023, 1023, signed=True),
        Item("profile_acceleration", 108, 4, "RW", 0, 0, 32767),
        Item("profile_velocity", 112, 4, "RW", 0, 0, 32767),
        Item("goal_position", 116, 4, "RW", 0, -pos, pos, signed=True),
        Item("realtime_tick", 120, 2, "R", 0, 0, 32767, live=True),
        Item("moving", 122, 1, "R", 0, 0, 1, live=True),
        Item("moving_status", 123, 1, "R", 0, 0, 255, live=True),
        Item("present_pwm", 124, 2, "R", 0, -885, 885, signed=True, live=True),
        Item("present_current" if xm else "present_load", 126, 2, "R", 0, -32768, 32767, signed=True,
             live=True),
        Item("present_velocity", 128, 4, "R", 0, -(2**31), 2**31 - 1, signed=True, live=True),
        Item("present_position", 132, 4, "R", 0, -(2**31), 2**31 - 1, signed=True, live=True),
        Item("velocity_trajectory", 136, 4, "R", 0, -(2**31), 2**31 - 1, signed=True, live=True),
        Item("position_trajectory", 140, 4, "R", 0, -(2**31), 2**31 - 1, signed=True, live=True),
        Item("present_input_voltage", 144, 2, "R", 120, 0, 65535, live=True),
        Item("present_temperature", 146, 1, "R", 35, 0, 255, live=True),
        Item("backup_ready", 147, 1, "R", 0, 0, 1),
    ]
    items += _indirect_items()
    if xm:
        items += [
            Item("current_limit", 38, 2, "RW", 1193, 0, 1193),
            Item("goal_current", 102, 2, "RW", 0, -1193, 1193, signed=True),
        ]
    items.sort(key=lambda it: it.addr)
    return Model(number, name, tuple(items))


MODELS = {
    "xm430-w350": _x_series(1020, "XM430-W350", xm=True),
    "xl430-w250": _x_series(1060, "XL430-W250", xm=False),
}


def get_model(name: str) -> Model:
    """The model called `name` (xm430-w350 | xl430-w250); ValueError otherwise."""
    try:
        return MODELS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown Dynamixel model {name!r}; expected one of {', '.join(MODELS)}") from None
