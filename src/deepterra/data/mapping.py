"""Which column of a user's log plays which role: a mapping from a TOML file (``[log]`` and ``[channels]``) and
``role=column`` pairs. No table library: the command line reads this module to build its options."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DataError, DeepterraError
from ..paths import read_toml, toml_table
from .signals import LABEL_ROLES, ROLES, wheel_role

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
    """Which column plays which role; a role may name a list of columns, one per wheel (``current = ["m1", "m2",
    "m3"]``), read as the channels ``current.1`` … and their mean as ``current`` (see :attr:`columns`)."""

    channels: dict[str, str | list[str]] = field(default_factory=dict)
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
        for role, columns in self.channels.items():
            if role not in ROLES:
                raise DeepterraError(f"log mapping: unknown role {role!r}; expected one of {', '.join(ROLES)}")
            if isinstance(columns, list) and not columns:
                raise DeepterraError(f"log mapping: {role} = []: expected a column, or a list of one per wheel")
            if isinstance(columns, list) and len(columns) > 1 and role in LABEL_ROLES:
                raise DeepterraError(
                    f"log mapping: {role} = {columns!r}: the true motion is one column (a label, not a wheel's)"
                )
        self.channels = {r: c[0] if isinstance(c, list) and len(c) == 1 else c for r, c in self.channels.items()}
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
        for role, column in self.columns.items():
            if column in seen:
                raise DeepterraError(
                    f"log mapping: roles {seen[column]} and {role} both map to {column!r}: expected "
                    "one column (or bag field) per role"
                )
            seen[column] = role

    @property
    def columns(self) -> dict[str, str]:
        """The column (or bag field) behind each channel: a role's own, or each wheel's (``current.1`` …)."""
        out = {}
        for role, columns in self.channels.items():
            if isinstance(columns, list):
                out.update({wheel_role(role, k): c for k, c in enumerate(columns, 1)})
            else:
                out[role] = columns
        return out

    @property
    def wheel_counts(self) -> dict[str, int]:
        """How many wheels each role several columns play names."""
        return {role: len(c) for role, c in self.channels.items() if isinstance(c, list)}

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
            wheels = isinstance(column, list) and column and all(isinstance(c, str) for c in column)
            if not isinstance(column, str) and not wheels:
                raise DataError(
                    path,
                    f"[channels] {role} = {column!r}: expected a column name (text), or a list of them, one per "
                    'wheel (["m1", "m2", "m3"])',
                )
        return cls(channels=channels, **log)

    def with_pairs(self, pairs: list[str]) -> LogMapping:
        """Apply ``role=column`` pairs; ``time``, ``run``, ``slip`` and ``terrain`` are accepted as roles too. A role
        given more than once names its wheels, in order (``current=m1 current=m2 current=m3``), in place of the
        mapping file's."""
        given: dict[str, list[str]] = {}
        fields = {}
        for pair in pairs:
            role, sep, column = pair.partition("=")
            if not sep or not column:
                raise DeepterraError(f"map {pair!r}: expected ROLE=COLUMN", parameter="map")
            if role in ("time", "run", "slip", "terrain"):
                fields[role] = column
            else:
                given.setdefault(role, []).append(column)
        channels = {**self.channels, **given}
        return LogMapping(**{**self.__dict__, **fields, "channels": channels})
