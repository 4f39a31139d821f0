"""Which column of a user's log plays which role: a mapping from a TOML file (``[log]`` and ``[channels]``) and
``role=column`` pairs. No table library: the command line reads this module to build its options."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DataError, DeepterraError
from ..paths import read_toml, toml_table
from .signals import ROLES

TIME_SCALE = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
#: How a units row under a log's header may write a time unit (``[ms]``, ``(s)``, ``µs``, ``sec``).
TIME_UNIT_NAMES = {
    **{name: name for name in TIME_SCALE},
    **dict.fromkeys(("sec", "secs", "second", "seconds"), "s"),
    **dict.fromkeys(("msec", "msecs", "millisecond", "milliseconds"), "ms"),
    **dict.fromkeys(("µs", "μs", "usec", "usecs", "microsecond", "microseconds"), "us"),
    **dict.fromkeys(("nsec", "nanosecond", "nanoseconds"), "ns"),
}
SLIP_SCALE = {"fraction": 1.0, "percent": 0.01}


#: The [log] keys of a mapping file and the type each takes.
LOG_KEYS = {
    "time": str,
    "time_unit": str,
    "run": str,
    "slip": str,
    "slip_unit": str,
    "delimiter": str,
    "wheel_radius": (int, float),
    "track_width": (int, float),
    "clock": str,
    "terrain": str,
    "rate": (int, float),
    "header_rows": int,
}


@dataclass
class LogMapping:
    """Which column plays which role."""

    channels: dict[str, str] = field(default_factory=dict)
    time: str = "time"
    time_unit: str | None = None  # None: a units row's, else seconds
    run: str | None = None
    slip: str | None = None
    slip_unit: str = "fraction"
    delimiter: str = ","
    wheel_radius: float | None = None
    track_width: float | None = None
    clock: str | None = None  # bags: the topic that sets the samples
    terrain: str | None = None  # a label column: each sample's terrain
    rate: float | None = None  # Hz: every run resampled onto one clock
    header_rows: int | None = None  # rows under a table's header that are not data (units); None: recognised

    def __post_init__(self):
        for role in self.channels:
            if role not in ROLES:
                raise DeepterraError(f"log mapping: unknown role {role!r}; expected one of {', '.join(ROLES)}")
        if self.time_unit is not None and self.time_unit not in TIME_SCALE:
            raise DeepterraError(f"log mapping: time_unit {self.time_unit!r}; expected one of {', '.join(TIME_SCALE)}")
        if self.slip_unit not in SLIP_SCALE:
            raise DeepterraError(f"log mapping: slip_unit {self.slip_unit!r}; expected fraction or percent")
        if len(self.delimiter) != 1 or self.delimiter in '\r\n"':
            raise DeepterraError(
                f"log mapping: delimiter {self.delimiter!r}; expected one character such as ',' or ';'"
            )
        for name, unit in (("wheel_radius", "m"), ("track_width", "m"), ("rate", "Hz")):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise DeepterraError(f"log mapping: {name} must be > 0 {unit}, got {value}")
        if self.header_rows is not None and not 0 <= self.header_rows <= 100:
            raise DeepterraError(f"log mapping: header_rows = {self.header_rows}: expected 0 to 100 rows")
        seen = {}
        for role, column in self.channels.items():
            if column in seen:
                raise DeepterraError(
                    f"log mapping: roles {seen[column]} and {role} both map to {column!r}: expected "
                    "one column (or bag field) per role"
                )
            seen[column] = role

    @classmethod
    def from_toml(cls, path: Path) -> LogMapping:
        cfg = read_toml(path, "log mapping")
        log, channels = toml_table(cfg, "log", path), toml_table(cfg, "channels", path)
        unknown = set(log) - set(LOG_KEYS)
        if unknown:
            raise DataError(
                path, f"[log] has unknown key {sorted(unknown)[0]!r}; expected {', '.join(sorted(LOG_KEYS))}"
            )
        for key, value in log.items():
            kind = LOG_KEYS[key]
            if isinstance(value, bool) or not isinstance(value, kind):
                expected = {str: "text", int: "a whole number"}.get(kind, "a number")
                raise DataError(path, f"[log] {key} = {value!r}: expected {expected}")
        for role, column in channels.items():
            if not isinstance(column, str):
                raise DataError(path, f"[channels] {role} = {column!r}: expected a column name (text)")
        return cls(channels=channels, **log)

    def with_pairs(self, pairs: list[str]) -> LogMapping:
        """Apply ``role=column`` pairs; ``time``, ``run``, ``slip`` and ``terrain`` are accepted as roles too."""
        channels = dict(self.channels)
        fields = {}
        for pair in pairs:
            role, sep, column = pair.partition("=")
            if not sep or not column:
                raise DeepterraError(f"map {pair!r}: expected ROLE=COLUMN", parameter="map")
            if role in ("time", "run", "slip", "terrain"):
                fields[role] = column
            else:
                channels[role] = column
        return LogMapping(**{**self.__dict__, **fields, "channels": channels})
