"""One TOML config for every daemon and client, with defaults for every key.

``load_config(path, sim=...)`` merges the file over ``default_config.toml``;
a key the defaults don't have, or a value of the wrong type, is a
``ConfigError`` naming the key and the file. Endpoints left empty are made
from ``network.host`` and ``network.base_port``.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

DEFAULTS_FILE = Path(__file__).with_name("default_config.toml")

# Port offsets from network.base_port: (stream, commands).
PORT_OFFSETS = {"reskin": 0, "franka": 2, "delta": 4, "world": 6, "camera": 8}
DEVICE_DAEMONS = ("reskin", "franka", "delta", "camera")


class ConfigError(ValueError):
    pass


def _merge(base: dict, over: dict, where: str, path: str = "") -> None:
    for key, value in over.items():
        dotted = f"{path}{key}"
        if key not in base:
            raise ConfigError(f"{where}: unknown key '{dotted}' (see hw_daemons/default_config.toml)")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: '{dotted}' must be a table")
            _merge(base[key], value, where, dotted + ".")
            continue
        default = base[key]
        ok = (isinstance(value, type(default)) and not (isinstance(value, bool) and not isinstance(default, bool))) \
            or (isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool))
        if not ok:
            raise ConfigError(
                f"{where}: '{dotted}' = {value!r} should be {type(default).__name__} like the default {default!r}"
            )
        base[key] = float(value) if isinstance(default, float) else value


class Config:
    """The merged config: ``cfg["sim.seed"]`` or ``cfg.section("daemons.reskin")``."""

    def __init__(self, data: dict, source: str = "defaults"):
        self.data, self.source = data, source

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

    def set(self, dotted: str, value: Any) -> None:
        """Override one key (validated like a file's), e.g. from the command line."""
        parts = dotted.split(".")
        over: dict = value
        for part in reversed(parts):
            over = {part: over}
        _merge(self.data, over, "override")
        _fill_endpoints(self.data)

    @property
    def daemons(self) -> list[str]:
        """Names of the enabled daemons (the world's only when simulating)."""
        d = self.data["daemons"]
        names = [n for n in d if d[n].get("enabled", True)]
        if not self.data.get("_sim"):
            names = [n for n in names if n != "world"]
        return names

    @property
    def reachable_daemons(self) -> list[str]:
        """Every daemon a client may find running: the world's too, since a client
        can't tell from a config file alone whether the daemons were started with --sim."""
        d = self.data["daemons"]
        return [n for n in d if d[n].get("enabled", True)]

    def endpoint(self, daemon: str, kind: str) -> str:
        """``kind`` is 'pub' or 'cmd'; a client connecting to a 0.0.0.0 bind uses loopback."""
        ep = self[f"daemons.{daemon}.{kind}"]
        return ep.replace("://0.0.0.0:", "://127.0.0.1:").replace("://*:", "://127.0.0.1:")

    def to_dict(self) -> dict:
        return copy.deepcopy(self.data)


def _fill_endpoints(data: dict) -> None:
    host, base = data["network"]["host"], int(data["network"]["base_port"])
    for name, sect in data["daemons"].items():
        off = PORT_OFFSETS.get(name)
        if off is None:
            continue
        if not sect.get("pub") or sect.get("_auto_pub"):
            sect["pub"], sect["_auto_pub"] = f"tcp://{host}:{base + off}", True
        if not sect.get("cmd") or sect.get("_auto_cmd"):
            sect["cmd"], sect["_auto_cmd"] = f"tcp://{host}:{base + off + 1}", True


def load_config(path: str | Path | None = None, sim: bool = False) -> Config:
    """Defaults, then the file at ``path`` if given; ``sim`` puts every device on its simulated backend."""
    with open(DEFAULTS_FILE, "rb") as f:
        data = tomllib.load(f)
    source = "defaults"
    if path is not None:
        p = Path(path)
        try:
            with open(p, "rb") as f:
                over = tomllib.load(f)
        except FileNotFoundError:
            raise ConfigError(f"config file {p} does not exist") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from None
        _merge(data, over, str(p))
        source = str(p)
    if sim:
        for name in DEVICE_DAEMONS:
            data["daemons"][name]["backend"] = "sim"
    data["_sim"] = sim or all(data["daemons"][n]["backend"] == "sim" for n in DEVICE_DAEMONS
                              if data["daemons"][n].get("enabled", True))
    _fill_endpoints(data)
    return Config(data, source)
