"""The always-visible status panel: daemons, skin rate, arm and gripper, session."""

from __future__ import annotations

from dataclasses import dataclass, field

from rich.text import Text
from textual.widgets import Static

_LIVENESS_STYLE = {"alive": "bold green", "stale": "bold yellow", "gone": "bold red"}
_LIVENESS_MARK = {"alive": "●", "stale": "◐", "gone": "○"}


@dataclass
class DaemonLine:
    """What the panel shows of one daemon."""

    name: str
    liveness: str                 # alive | stale | gone
    state: str = ""               # the daemon's own state (running, device_gone, ...)
    detail: str = ""              # a short device summary: rate and drops, gripper or arm state


@dataclass
class StationStatus:
    """A snapshot of everything the status panel shows; built off the UI thread."""

    daemons: list[DaemonLine] = field(default_factory=list)
    session: str = ""
    cloth: str = ""
    log_folder: str = ""
    classifier: str = ""
    activity: str = "idle"
    paused_reason: str | None = None


def _fmt_rate(detail: dict) -> str:
    rate = detail.get("rate_hz")
    drops = detail.get("drops", 0) or 0
    gaps = detail.get("missed", 0) or 0
    parts = []
    if isinstance(rate, (int, float)):
        parts.append(f"{rate:5.0f} Hz")
    parts.append(f"drops {int(drops) + int(gaps)}")
    return " ".join(parts)


def summarize_daemon(name: str, liveness: str, state: str, detail: dict) -> DaemonLine:
    """Turn a daemon's heartbeat fields into the panel's one-line summary.

    The skin shows its rate and drops, the gripper open/closed, the arm its z
    and motion; any device's last error is appended so the operator sees why.
    """
    health = detail.get("health") or {}
    bits: list[str] = []
    if name == "reskin":
        bits.append(_fmt_rate(detail))
    elif name == "delta":
        grip = health.get("gripper") or health.get("state") or health.get("closed")
        if isinstance(grip, bool):
            grip = "closed" if grip else "open"
        if grip:
            bits.append(str(grip))
    elif name == "franka":
        z = health.get("z")
        if z is None and isinstance(health.get("position"), (list, tuple)) and len(health["position"]) == 3:
            z = health["position"][2]
        if isinstance(z, (int, float)):
            bits.append(f"z {z * 1000:.1f} mm")
        motion = health.get("motion") or health.get("moving")
        if isinstance(motion, bool):
            motion = "moving" if motion else "still"
        if motion:
            bits.append(str(motion))
    if detail.get("last_error") and state not in ("running", ""):
        bits.append(str(detail["last_error"])[:40])
    return DaemonLine(name, liveness, state, "  ".join(bits))


class StatusPanel(Static):
    """Daemons alive / stale / gone, skin rate and drops, arm and gripper, session and folders."""

    DEFAULT_CSS = """
    StatusPanel { height: auto; padding: 0 1; }
    """

    def __init__(self, **kwargs) -> None:
        super().__init__("", **kwargs)
        self._last: StationStatus | None = None
        self._lines = -1

    def show(self, status: StationStatus) -> None:
        """Redraw only when something changed (the poll runs several times a second)."""
        if status == self._last:
            return
        self._last = status
        text = self.render_status(status)
        # A new layout only when the number of lines changes: most updates are a
        # rate or a state word, and re-laying out the screen twice a second is waste.
        width = max(self.size.width - 2, 20)
        lines = sum(-(-max(len(line), 1) // width) for line in text.plain.split("\n"))
        self.update(text, layout=lines != self._lines)
        self._lines = lines

    @staticmethod
    def render_status(status: StationStatus) -> Text:
        line = Text()
        if not status.daemons:
            line.append("no daemons known yet", style="dim")
        for i, d in enumerate(status.daemons):
            if i:
                line.append("  │  ", style="dim")
            style = _LIVENESS_STYLE.get(d.liveness, "bold")
            line.append(f"{_LIVENESS_MARK.get(d.liveness, '?')} {d.name} ", style=style)
            line.append(d.liveness, style=style)
            if d.state and d.state != "running":
                line.append(f" ({d.state})", style="yellow")
            if d.detail:
                line.append(f" {d.detail}")
        line.append("\n")
        line.append("session ", style="dim")
        line.append(status.session or "—", style="bold")
        line.append("    cloth ", style="dim")
        line.append(status.cloth or "—")
        line.append("    logs ", style="dim")
        line.append(status.log_folder or "—")
        line.append("    model ", style="dim")
        line.append(status.classifier or "none yet")
        line.append("    ")
        if status.paused_reason:
            line.append(f" PAUSED: {status.paused_reason} ", style="bold white on red")
        else:
            line.append(status.activity, style="italic")
        return line
