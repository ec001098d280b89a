"""One TOML config for every daemon and client: typed sections, every value checked at load.

Each ``[section]`` is a frozen dataclass below, and its fields' defaults are the
only place a default is written. ``load_config(path, sim=...)`` reads the file
over those defaults and checks every value: a key that does not exist, a value
of the wrong type, out of range, or at odds with another section (a start pose
outside the limits, ports past 65535) is a one-line ``ConfigError`` naming the
key and the file. ``hw_daemons/default_config.toml`` lists every key with its
default and meaning; it is generated from the dataclasses::

    .venv/bin/python -m hw_daemons.config > hw_daemons/default_config.toml

Typed access: ``config.sim.speed``, ``config.limits`` (a ``SafetyLimits``),
``config.heights``, ``config.daemon("franka").speed``. Dotted access, for the
consumers that read plain values: ``config["heights.step"]``,
``config.get("sim.seed", 0)``, ``config.section("daemons.reskin")`` (endpoints
filled in).

Adding a daemon's section: a ``DaemonSection`` subclass below, its name in
``DAEMON_SECTIONS`` and its port offset in ``PORT_OFFSETS``.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .franka.backend import LimitViolation, SafetyLimits

DEFAULTS_FILE = Path(__file__).with_name("default_config.toml")

# Port offsets from network.base_port: stream (PUB) at the offset, commands (ROUTER) at +1.
PORT_OFFSETS = {"reskin": 0, "franka": 2, "delta": 4, "world": 6, "camera": 8}
DEVICE_DAEMONS = ("reskin", "franka", "delta", "camera")
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")

# Names the original lab's configs used for [heights] keys: named in the error.
_OLD_NAMES = {"heights.increment": "heights.step", "heights.closed_loop_start": "heights.feedback_start",
              "heights.jitter": "heights.episode_jitter", "heights.T": "heights.max_attempts",
              "heights.no_layers": "heights.no_layer", "heights.zero_layers": "heights.no_layer"}


class ConfigError(ValueError):
    """A config value that cannot be used; the message is one line naming the key and the file."""


# -- declaring keys ---------------------------------------------------------------

Check = Callable[[Any], "str | None"]   # a value -> what is wrong with it, or None


def key(default: Any, doc: str, check: Check | None = None) -> Any:
    """A config key: its default, what it means (default_config.toml's comment), its check."""
    meta = {"doc": doc, "check": check}
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


def positive(v) -> str | None:
    return None if v > 0 else "must be > 0"


def non_negative(v) -> str | None:
    return None if v >= 0 else "must be >= 0"


def at_least(n) -> Check:
    return lambda v: None if v >= n else f"must be >= {n}"


def one_of(*names: str, upper: bool = False) -> Check:
    def check(v):
        return None if (v.upper() if upper else v) in names else f"must be one of {', '.join(names)}"
    return check


def count(n: int, then: Check | None = None) -> Check:
    def check(v):
        if len(v) != n:
            return f"needs {n} numbers, got {len(v)}"
        return then(v) if then else None
    return check


def non_empty(v) -> str | None:
    return None if v.strip() else "must not be empty"


def _host(v) -> str | None:
    if not v.strip():
        return "must not be empty"
    if any(c.isspace() for c in v) or "/" in v:
        return "must be a host name or address (like 127.0.0.1 or 0.0.0.0), no spaces or tcp://"
    return None


def _known_cloth(v) -> str | None:
    from .world.cloth import CLOTHS      # the world's list is the one list of cloths

    return None if v in CLOTHS else f"is not a known cloth: use one of {', '.join(CLOTHS)}"


def _log_file(v) -> str | None:
    if not v:
        return None
    p = Path(v).expanduser()
    if p.is_dir():
        return "is a folder, not a file"
    if not p.parent.is_dir():
        return f"is in a folder that does not exist ({p.parent})"
    return None


def _endpoint(v) -> str | None:
    if v == "":
        return None          # made from network.host and network.base_port
    if v.startswith(("ipc://", "inproc://")):
        return None
    port = _tcp_port(v)
    if port is None:
        return "must be tcp://HOST:PORT (or empty for the default)"
    return None if 1 <= port <= 65535 else f"has port {port}, outside 1-65535"


def _tcp_port(endpoint: str) -> int | None:
    if not endpoint.startswith("tcp://") or ":" not in endpoint[6:]:
        return None
    tail = endpoint.rsplit(":", 1)[1]
    return int(tail) if tail.isdigit() else None


# -- the sections -------------------------------------------------------------------

@dataclass(frozen=True)
class Network:
    host: str = key("127.0.0.1", "bind address of every daemon; loopback unless you mean otherwise",
                    _host)
    base_port: int = key(5550, "each daemon takes two ports from here: stream (PUB) and commands (ROUTER)",
                         lambda v: None if 1 <= v <= 65535 - max(PORT_OFFSETS.values()) - 1 else
                         f"must be 1-{65535 - max(PORT_OFFSETS.values()) - 1}: the daemons' ports run "
                         f"from base_port to base_port + {max(PORT_OFFSETS.values()) + 1}, at most 65535")
    # CurveZMQ keys made by `singulate keys` (hw_daemons.auth); paths relative to this file's folder
    server_secret_key: str = key("", "robot PC: the daemons' key pair (server.key_secret); needed to bind "
                                 "any host that is not loopback")
    allowed_clients: str = key("", "robot PC: folder of the client public keys (*.key) allowed in")
    client_secret_key: str = key("", "client machines: this machine's key pair (client.key_secret)")
    server_public_key: str = key("", "client machines: the daemons' public key (server.key)")


@dataclass(frozen=True)
class Logging:
    level: str = key("INFO", "DEBUG | INFO | WARNING | ERROR | CRITICAL", one_of(*LOG_LEVELS, upper=True))
    file: str = key("", "also log to this file when set (its folder must exist)", _log_file)


@dataclass(frozen=True)
class Sim:
    seed: int = key(0, "seeds the simulated world (stack, grasps, tactile patterns, noise)",
                    lambda v: None if 0 <= v < 2**63 else "must be 0 or more (and below 2**63)")
    speed: float = key(1.0, "simulated seconds per real second", positive)
    cloth: str = key("gray_towel", "gray_towel | white_towel | patterned_cloth", _known_cloth)
    start: tuple[float, ...] = key((0.45, 0.0, 0.26), "arm start pose (m): the 30 degree tilt, above the "
                                   "stack edge; inside [limits]", count(3))


@dataclass(frozen=True)
class Heights:
    """The grasp protocol's geometry and heights (metres), config ``[heights]``.

    Heights are the absolute z of the fingertips during the slide, as in the
    original lab's configs (see docs/architecture.md, "The simulated world").
    ``open_loop`` maps a layer count (1, 2, 3) to its hand-tuned height; in
    TOML it is a list in layer order.
    """

    open_loop: dict[int, float] = key({1: 0.237, 2: 0.235, 3: 0.228},
                                      "hand-tuned heights for 1, 2, 3 layers; also the nominal height "
                                      "of training episodes with that label")
    no_layer: float = key(0.245, "nominal height of a training episode with label 0 (a pinch above "
                                 "the stack)", positive)
    random_range: tuple[float, ...] = key((0.233, 0.239), "range of the Random-* methods' heights",
                                          count(2, lambda v: None if v[0] < v[1] else
                                                "must be [low, high] with low < high"))
    feedback_start: float = key(0.239, "first height of the Feedback-* methods", positive)
    step: float = key(0.002, "height change per feedback step", positive)
    episode_jitter: float = key(0.002, "training episodes draw the height within +- this of the nominal",
                                non_negative)
    max_attempts: int = key(10, "at most this many attempts per trial (T)", at_least(1))
    d_slide: float = key(0.04, "slide towards the stack (+x) before closing", positive)
    d_lift: float = key(0.02, "lift before closing", non_negative)
    final_lift: float = key(0.04, "the final lift that tests the grasp", non_negative)

    @property
    def random_low(self) -> float:
        return self.random_range[0]

    @property
    def random_high(self) -> float:
        return self.random_range[1]

    def nominal(self, layers: int) -> float:
        """Nominal approach height of a training episode for ``layers`` (0-3)."""
        if layers == 0:
            return self.no_layer
        try:
            return float(self.open_loop[layers])
        except KeyError:
            raise ValueError(f"intended_layers must be 0-3, got {layers!r}") from None

    def all_heights(self) -> dict[str, float]:
        """Every height a grasp may go to, by key (to check against the limits)."""
        out = {f"open_loop[{k}]": v for k, v in self.open_loop.items()}
        out.update({"no_layer + episode_jitter": self.no_layer + self.episode_jitter,
                    "random_range[0]": self.random_low, "random_range[1]": self.random_high,
                    "feedback_start": self.feedback_start})
        lowest = min(self.open_loop.values())
        out["open_loop - episode_jitter"] = lowest - self.episode_jitter
        return out

    @classmethod
    def from_config(cls, config: Mapping | None) -> "Heights":
        """The ``heights`` table of a plain config dict (a session record's), missing keys at their defaults.

        Takes the TOML form (``open_loop`` a list, ``random_range``) and the
        form session records store (``open_loop`` a table ``{"1": h1, ...}``,
        ``random_low`` / ``random_high``). Unknown keys are ignored: records
        are read as they were written.
        """
        if isinstance(config, Config):
            return config.heights
        section = config.get("heights") if isinstance(config, Mapping) else None
        if not section:
            return cls()
        section = dict(section)
        if "random_low" in section or "random_high" in section:
            d = cls()
            section["random_range"] = [section.pop("random_low", d.random_low),
                                       section.pop("random_high", d.random_high)]
        table = {k: v for k, v in section.items() if k in cls.__dataclass_fields__}
        return _build_section(cls, table, "heights", "session record")


@dataclass(frozen=True)
class DaemonSection:
    """Keys every daemon has; a device daemon's section adds its own."""

    enabled: bool = key(True, "run this daemon")
    pub: str = key("", "stream endpoint; empty: tcp://{host}:{base_port + offset}", _endpoint)
    cmd: str = key("", "command endpoint; empty: the stream's port + 1", _endpoint)


@dataclass(frozen=True)
class Reskin(DaemonSection):
    backend: str = key("serial", "serial | sim", one_of("serial", "sim"))
    port: str = key("/dev/serial/by-id/usb-Adafruit_QT_Py_M0-if00", "the board's serial port (by-id "
                    "survives replugging)")
    format: str = key("binary", "binary | ascii: the board's firmware", one_of("binary", "ascii"))
    board: int = key(1, "sim only: which real board (1-3) the simulated skin copies",
                     lambda v: None if v in (1, 2, 3) else "must be 1, 2 or 3")


@dataclass(frozen=True)
class Franka(DaemonSection):
    backend: str = key("franky", "franky | sim", one_of("franky", "sim"))
    host: str = key("172.16.0.2", "the arm's FCI address", non_empty)
    speed: float = key(0.1, "relative dynamics factor of a move when the client gives none "
                            "(within limits.min_speed_factor .. max_speed_factor)", positive)
    start_joints: tuple[float, ...] = key((-1.2450, 1.7520, 1.5314, -1.9610, -0.8553, 2.1570, 1.2291),
                                          "rad; the 30 degree tilt", count(7))
    publish_hz: float = key(100.0, "rate of the arm stream (daemon clock)", at_least(50))
    sim_max_velocity: float = key(0.75, "sim: Cartesian speed (m/s) at factor 1.0, so 0.075 m/s at 0.1",
                                  positive)
    sim_max_acceleration: float = key(3.0, "sim: m/s^2 at factor 1.0", positive)
    sim_rate_hz: float = key(100.0, "sim: pose updates to the world per simulated second", at_least(50))


@dataclass(frozen=True)
class Delta(DaemonSection):
    backend: str = key("serial", "serial | sim", one_of("serial", "sim"))
    port: str = key("/dev/serial/by-id/usb-Adafruit_Feather_M0-if00", "the gripper's serial port")
    baudrate: int = key(57600, "57600 for the original firmware", positive)
    ack_timeout_s: float = key(3.0, "a move not acknowledged ('~') within this is a device_error", positive)
    reset_wait_s: float = key(2.0, "opening the port resets the board (DTR); wait this long before "
                                   "commanding", non_negative)
    expect_ack: bool = key(True, "false only for a firmware built without the '~' answer: moves then wait "
                                 "no_ack_wait_s blindly")
    no_ack_wait_s: float = key(1.0, "that blind wait", non_negative)
    push_cm: float = key(1.7, "fingertip x in the open / pinch poses (the original's pf)", positive)
    fingertip_z_cm: float = key(3.0, "fingertip height in those poses")
    publish_hz: float = key(20.0, "rate of the gripper stream when nothing changes", positive)
    sim_actuator_speed_m_s: float = key(0.015, "sim: actuator stroke speed (a pinch then takes ~0.45 s)",
                                        positive)
    sim_settle_s: float = key(0.05, "sim: PI loops settling at the end of a move", non_negative)


def _fps(v) -> str | None:
    return None if 0 < v <= 1000 else "must be in (0, 1000]"


def _pixels(v) -> str | None:
    return None if 16 <= v <= 4096 else "must be 16..4096 px"


def _record_crop(v) -> str | None:
    return None if v == 0 or 16 <= v <= 4096 else "must be 0 (the whole frame) or 16..4096 px"


@dataclass(frozen=True)
class Camera(DaemonSection):
    backend: str = key("opencv", "opencv | sim", one_of("opencv", "sim"))
    device: str = key("/dev/video0", "a V4L2 path (/dev/v4l/by-id/... survives replugging) or an OpenCV "
                      "index like \"0\"")
    width: int = key(640, "frame size asked of the camera (px); the simulated camera renders this size", _pixels)
    height: int = key(480, "frame height (px)", _pixels)
    fps: float = key(30.0, "frame rate asked of the camera", _fps)
    sim_fps: float = key(50.0, "sim: frames per simulated second (the simulated ReSkin's 400 Hz / 8, the "
                               "paper's ratio)", _fps)
    # what the station keeps of the frames it records with episodes and attempts (analysis/frames.py)
    record_crop: int = key(360, "station: keep this square (px) around the sensor (the loaded image "
                                "classifier's centre, else the frame's centre), the part the classifier "
                                "crops (the paper's 360 x 360); 0 keeps the whole frame", _record_crop)
    record_compress: bool = key(False, "station: deflate recorded frames files (a camera's noisy frames "
                                       "shrink only to ~0.6, at a CPU cost between grasps)")


@dataclass(frozen=True)
class World(DaemonSection):
    """The simulated world's own command endpoint (only with --sim)."""

    # no keys of its own


#: [daemons.<name>] sections, in start order
DAEMON_SECTIONS: dict[str, type[DaemonSection]] = {"reskin": Reskin, "franka": Franka, "delta": Delta,
                                                   "camera": Camera, "world": World}

#: the top-level sections (``daemons`` holds DAEMON_SECTIONS)
SECTIONS: dict[str, type] = {"network": Network, "logging": Logging, "sim": Sim, "heights": Heights,
                             "limits": SafetyLimits}

_SECTION_DOCS = {
    "network": None, "logging": None, "sim": "the simulated world",
    "heights": "absolute fingertip z (m) during the slide, as the original lab's configs",
    "limits": "enforced on every arm motion whatever a client asks (hw_daemons/franka/backend.py)",
    "camera": "the webcam beside the gripper, for the image classifiers (the paper's baselines)",
    "world": "the simulated world's own command endpoint (only with --sim)",
}
_LIMIT_DOCS = {
    "x_min": "workspace box of the end effector (m, robot base frame)",
    "z_min": "the table floor, as the original",
    "max_step": "longest single relative move (m); the original aborted above 0.3, a lab would set ~0.1",
    "min_speed_factor": "slowest relative dynamics factor (slower moves would take too long)",
    "max_speed_factor": "cap on the relative dynamics factor",
    "max_move_s": "a motion still running after this (s) is stopped and reported",
}


# -- reading and checking ---------------------------------------------------------

def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _coerce(value: Any, typ: Any, default: Any) -> tuple[Any, str | None]:
    """(the value as the field's type, or what is wrong with its type)."""
    if typ is bool:
        return value, None if isinstance(value, bool) else "should be true or false"
    if typ is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        return value, None if ok else f"should be an integer like the default {default!r}"
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return value, f"should be float like the default {default!r}"
        return float(value), None if math.isfinite(value) else "must be a finite number"
    if typ is str:
        return value, None if isinstance(value, str) else f"should be a string like the default {default!r}"
    origin = typing.get_origin(typ)
    if origin in (tuple, dict):    # lists of numbers; dict[int, float]: a list in layer order or a table
        if origin is dict and isinstance(value, Mapping):
            try:
                items = sorted((int(k), v) for k, v in value.items())
            except (TypeError, ValueError):
                return value, "should be a list of numbers or a table {\"1\" = ..., \"2\" = ...}"
            keys, values = [k for k, _ in items], [v for _, v in items]
        elif isinstance(value, (list, tuple)):
            keys, values = list(range(1, len(value) + 1)), list(value)
        else:
            return value, f"should be a list of numbers like the default {_show(default)}"
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            return value, "should be a list of numbers"
        if not all(math.isfinite(v) for v in values):
            return value, "must hold finite numbers only"
        if origin is tuple:
            return tuple(float(v) for v in values), None
        if keys != sorted(default):
            return value, f"needs heights for layers {', '.join(map(str, sorted(default)))}"
        return {k: float(v) for k, v in zip(keys, values)}, None
    raise TypeError(f"config key type {typ!r} is not supported")    # a programming error here


def _build_section(cls: type, table: Any, name: str, where: str) -> Any:
    """One section's dataclass from its TOML table, every key checked; ConfigError otherwise."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: '{name}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    values = {}
    for k, value in table.items():
        dotted = f"{name}.{k}"
        if k not in fields:
            raise ConfigError(f"{where}: unknown key '{dotted}'{_suggest(dotted, name, fields)} "
                              f"(every key: hw_daemons/default_config.toml)")
        f = fields[k]
        value, problem = _coerce(value, hints[k], getattr(defaults, k))
        check = f.metadata.get("check")
        if problem is None and check is not None:
            problem = check(value)
        if problem:
            raise ConfigError(f"{where}: '{dotted}' = {_show(table[k])} {problem}")
        values[k] = value
    try:
        return cls(**values)
    except ValueError as exc:    # a section's own rules (SafetyLimits: finite, ordered)
        raise ConfigError(f"{where}: {exc}") from None


def _suggest(dotted: str, name: str, fields) -> str:
    if dotted in _OLD_NAMES:
        return f" (the original lab's name; here it is '{_OLD_NAMES[dotted]}')"
    close = difflib.get_close_matches(dotted.rsplit(".", 1)[1], list(fields), n=1)
    return f" (did you mean '{name}.{close[0]}'?)" if close else ""


def _build(over: Mapping, where: str, sim: bool) -> dict[str, Any]:
    """Every section from the merged TOML tables ``over``; the cross-section checks too."""
    if not isinstance(over, Mapping):
        raise ConfigError(f"{where}: the config must be a table")
    for name in over:
        if name not in SECTIONS and name != "daemons":
            close = difflib.get_close_matches(name, [*SECTIONS, "daemons"], n=1, cutoff=0.4)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"{where}: unknown section '{name}'{hint} (every key: "
                              f"hw_daemons/default_config.toml)")
    sections = {name: _build_section(cls, over.get(name, {}), name, where) for name, cls in SECTIONS.items()}
    daemons_over = over.get("daemons", {})
    if not isinstance(daemons_over, Mapping):
        raise ConfigError(f"{where}: 'daemons' must be a table")
    for name in daemons_over:
        if name not in DAEMON_SECTIONS:
            raise ConfigError(f"{where}: unknown key 'daemons.{name}' (daemons: {', '.join(DAEMON_SECTIONS)})")
    daemons = {name: _build_section(cls, daemons_over.get(name, {}), f"daemons.{name}", where)
               for name, cls in DAEMON_SECTIONS.items()}
    if sim:
        for name in DEVICE_DAEMONS:
            daemons[name] = dataclasses.replace(daemons[name], backend="sim")
    sections["daemons"] = daemons
    _check_across(sections, where)
    return sections


def _check_across(s: dict[str, Any], where: str) -> None:
    """The checks that need two sections: every value alone was fine."""
    limits: SafetyLimits = s["limits"]
    try:
        limits.check_pose(s["sim"].start, what="sim.start")
    except LimitViolation as exc:
        raise ConfigError(f"{where}: {exc}") from None
    try:
        limits.check_speed(s["daemons"]["franka"].speed)
    except LimitViolation as exc:
        raise ConfigError(f"{where}: daemons.franka.{exc}") from None
    for what, z in s["heights"].all_heights().items():
        if not limits.z_min <= z <= limits.z_max:
            raise ConfigError(f"{where}: heights.{what} = {z:.4g} m is outside limits.z_min .. z_max = "
                              f"{limits.z_min:g} .. {limits.z_max:g} m: every grasp there would be refused")
    for name in ("reskin", "delta"):
        sect = s["daemons"][name]
        if sect.enabled and sect.backend == "serial" and not sect.port.strip():
            raise ConfigError(f"{where}: daemons.{name}.port is empty: set the board's "
                              f"/dev/serial/by-id/... path (or backend = \"sim\")")
    cam = s["daemons"]["camera"]
    if cam.enabled and cam.backend == "opencv" and not cam.device.strip():
        raise ConfigError(f"{where}: daemons.camera.device is empty: set /dev/v4l/by-id/... or an index "
                          f"like \"0\" (or backend = \"sim\")")
    seen: dict[int, str] = {}
    for name, sect in s["daemons"].items():
        if not sect.enabled:
            continue
        for kind in ("pub", "cmd"):
            port = _tcp_port(_endpoint_of(s["network"], name, sect, kind))
            if port is None:
                continue
            if port in seen:
                raise ConfigError(f"{where}: daemons.{name}.{kind} uses port {port}, as {seen[port]} does")
            seen[port] = f"daemons.{name}.{kind}"


def _endpoint_of(network: Network, name: str, sect: DaemonSection, kind: str) -> str:
    explicit = getattr(sect, kind)
    if explicit:
        return explicit
    return f"tcp://{network.host}:{network.base_port + PORT_OFFSETS[name] + (kind == 'cmd')}"


def _plain(value: Any) -> Any:
    """A section's values as TOML / JSON-friendly plain data (lists, str keys)."""
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return list(value)
    return value


def _merge(base: dict, over: Mapping) -> None:
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            _merge(base[k], v)
        else:
            base[k] = copy.deepcopy(v)


# -- the config ---------------------------------------------------------------------

class Config:
    """The checked config: typed sections, plus dotted access to plain values.

    ``config.sim``, ``config.heights``, ``config.limits``, ``config.network``,
    ``config.logging``: the section dataclasses; ``config.daemon(name)``: a
    daemon's. ``config["sim.seed"]``, ``config.get(...)``,
    ``config.section("daemons.reskin")``: plain values, endpoints filled in.
    """

    def __init__(self, over: Mapping, source: str = "defaults", sim: bool = False):
        self._over = copy.deepcopy(dict(over))
        self.source, self._sim_flag = source, sim
        self._adopt(_build(self._over, source, sim))

    def _adopt(self, sections: dict[str, Any]) -> None:
        self.network: Network = sections["network"]
        self.logging: Logging = sections["logging"]
        self.sim: Sim = sections["sim"]
        self.heights: Heights = sections["heights"]
        self.limits: SafetyLimits = sections["limits"]
        self._daemons: dict[str, DaemonSection] = sections["daemons"]
        self.simulated = self._sim_flag or all(self._daemons[n].backend == "sim" for n in DEVICE_DAEMONS
                                               if self._daemons[n].enabled)
        data = {name: _plain(sections[name]) for name in SECTIONS}
        data["daemons"] = {}
        for name, sect in self._daemons.items():
            plain = _plain(sect)
            plain["pub"] = _endpoint_of(self.network, name, sect, "pub")
            plain["cmd"] = _endpoint_of(self.network, name, sect, "cmd")
            data["daemons"][name] = plain
        self.data = data

    def daemon(self, name: str) -> DaemonSection:
        """The typed ``[daemons.<name>]`` section (endpoints as written: use :meth:`bind_endpoint`)."""
        return self._daemons[name]

    def bind_endpoint(self, daemon: str, kind: str) -> str:
        """Where daemon ``daemon`` binds its ``kind`` ('pub' | 'cmd') socket."""
        return self.data["daemons"][daemon][kind]

    def endpoint(self, daemon: str, kind: str) -> str:
        """``kind`` is 'pub' or 'cmd'; a client connecting to a 0.0.0.0 bind uses loopback."""
        ep = self.bind_endpoint(daemon, kind)
        return ep.replace("://0.0.0.0:", "://127.0.0.1:").replace("://*:", "://127.0.0.1:")

    @property
    def daemons(self) -> list[str]:
        """Names of the enabled daemons (the world's only when simulating)."""
        names = [n for n, s in self._daemons.items() if s.enabled]
        return names if self.simulated else [n for n in names if n != "world"]

    @property
    def reachable_daemons(self) -> list[str]:
        """Every daemon a client may find running: the world's too, since a client
        can't tell from a config file alone whether the daemons were started with --sim."""
        return [n for n, s in self._daemons.items() if s.enabled]

    # -- dotted access to plain values
    def __getitem__(self, dotted: str) -> Any:
        node: Any = self.data
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                raise KeyError(f"config has no '{dotted}'")
            node = node[part]
        return node

    def get(self, dotted: str, default: Any = None) -> Any:
        try:
            return self[dotted]
        except KeyError:
            return default

    def section(self, dotted: str) -> dict:
        value = self[dotted]
        if not isinstance(value, dict):
            raise ConfigError(f"'{dotted}' is not a table")
        return value

    def set(self, dotted: str, value: Any, where: str = "command line") -> None:
        """Override one key, checked like a file's (with every cross check); unchanged on error."""
        over = copy.deepcopy(self._over)
        node = over
        parts = dotted.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{where}: '{dotted}' is not a key")
        node[parts[-1]] = value
        self._adopt(_build(over, where, self._sim_flag))
        self._over = over

    def to_dict(self) -> dict:
        """Every value as plain data (what a session record keeps)."""
        return copy.deepcopy(self.data)


def as_config(config: "Config | Mapping | None") -> Config:
    """A :class:`Config` from a Config (as it is), a plain dict of sections (``to_dict()``'s,
    a session record's) or None (the defaults): for code that takes either."""
    if isinstance(config, Config):
        return config
    return Config(dict(config or {}), "config")


def load_config(path: str | Path | None = None, sim: bool = False) -> Config:
    """The defaults, then the file at ``path`` if given; ``sim`` puts every device on its simulated backend."""
    if path is None:
        return Config({}, "defaults", sim)
    p = Path(path)
    try:
        with open(p, "rb") as f:
            over = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {p} is a folder") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML: {str(exc).splitlines()[0]}") from None
    except OSError as exc:
        raise ConfigError(f"config file {p} cannot be read: {exc.strerror or exc}") from None
    return Config(over, str(p), sim)


# -- default_config.toml, generated ---------------------------------------------------

def _key_lines(obj: Any, docs: Mapping[str, str] | None = None) -> list[str]:
    import tomli_w

    lines = []
    for f in dataclasses.fields(obj):
        doc = (docs or {}).get(f.name, f.metadata.get("doc"))
        if doc:
            lines.append(f"# {doc}")
        value = _plain(getattr(obj, f.name))
        if isinstance(value, dict):                 # heights.open_loop: a list in layer order
            value = [value[k] for k in sorted(value, key=int)]
        lines.append(tomli_w.dumps({f.name: value}).rstrip("\n"))
    return lines


def defaults_toml() -> str:
    """The text of hw_daemons/default_config.toml: every key, its default and its meaning."""
    out = ["# Singulate's defaults, generated from hw_daemons/config.py (the one place they are",
           "# written): .venv/bin/python -m hw_daemons.config > hw_daemons/default_config.toml",
           "# A config file given with --config overrides any of these keys; a key that is not here",
           "# is an error (it is probably a typo). Every value is checked when the config is loaded.",
           ""]
    for name, cls in SECTIONS.items():
        out.append(f"[{name}]" + (f"  # {_SECTION_DOCS[name]}" if _SECTION_DOCS.get(name) else ""))
        out += _key_lines(cls(), _LIMIT_DOCS if cls is SafetyLimits else None)
        out.append("")
    for name, cls in DAEMON_SECTIONS.items():
        out.append(f"[daemons.{name}]" + (f"  # {_SECTION_DOCS[name]}" if name in _SECTION_DOCS else ""))
        out += _key_lines(cls())
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(defaults_toml(), end="")
