"""What every tab pane of the station has: hooks the app calls on the UI thread.

Engine events arrive as Textual messages (``station.messages``): a pane
handles the kinds it shows with ``on_<kind>`` methods.
"""

from __future__ import annotations

from textual.containers import Vertical


class StationPane(Vertical):
    """A tab's content. The app calls these hooks on the UI thread only."""

    engine = None

    def engine_attached(self, engine) -> None:
        """The session is open: show its state."""
        self.engine = engine

    def focus_main(self) -> None:
        """Give the keyboard to this pane, so its single-key bindings work."""
        self.focus()

    def robot_finished(self, message) -> None:
        """A robot-moving call ended (``station.app.RobotFinished``)."""

    @property
    def shown(self) -> bool:
        """Whether the pane's tab is the active one (hidden panes skip redraws)."""
        parent = self.parent
        return bool(parent is not None and parent.display and self.is_on_screen)
