"""The operator station: a Textual app over the experiment engine.

Built by :func:`make_app` so tests can make it with a chosen config and an
in-process rig. Threads follow the Dolphie pattern: one worker per live
source (the status poll; the robot worker running the engine's blocking
calls), and the UI changes only on its own thread, when a worker's message
arrives. Each engine event is posted as the Textual message of its kind
(``station.messages``) to the app and to every pane (posting is thread-safe
and never blocks the robot). The robot's busy flag is the run control's
(``station.run_control``), claimed here when a robot call starts and released
when its result is back. The live plot is refreshed by a
timer on the UI thread from the recorder's ring buffer; recording itself
happens in the recorder's thread, never here.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

from textual import work
from textual.worker import get_current_worker
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.message import Message
from textual.widgets import Footer, Header, Static, TabbedContent, TabPane, Tabs

from station import messages
from station.engine import Engine
from station.events import EngineEvent
from station.messages import message_for
from station.rig import RigError
from station.run_control import EngineBusy, EngineError, EngineStopped, Run, RunControl
from station.screens.collect import CollectPane
from station.screens.quit import QuitScreen
from station.screens.results import ResultsPane
from station.screens.trials import TrialsPane
from station.widgets.reskin_plot import ReskinPlot, recent_readings
from station.widgets.status_panel import StationStatus, StatusPanel, summarize_daemon

RELEASE_STOP = "release the emergency stop"

#: Seconds of ReSkin history the live plot spans (on the skin's own clock).
PLOT_SECONDS = 4.0


class StatusSnapshot(Message):
    """The status poll's latest snapshot (built in the poll worker)."""

    def __init__(self, status: StationStatus) -> None:
        super().__init__()
        self.status = status


class RobotFinished(Message):
    """A robot-moving engine call ended; ``error`` says why if it failed."""

    def __init__(self, what: str, run: Run, result: Any = None,
                 error: BaseException | None = None) -> None:
        super().__init__()
        self.what, self.run, self.result, self.error = what, run, result, error


@dataclass
class StationOptions:
    """What the station shows about where things are (set by the launcher)."""

    log_folder: str = ""
    classifier: str = ""
    status_interval_s: float = 0.25
    plot_hz: float = 10.0


class StationApp(App):
    """The operator station. Use :func:`make_app` to build one."""

    CSS_PATH = "app.tcss"
    TITLE = "Singulate station"
    # No command palette: its footer entry would push the safety keys off an 80-column screen.
    ENABLE_COMMAND_PALETTE = False

    BINDINGS = [
        # Safety first: both work on every screen. Escape is the panic key and
        # takes priority over any widget; abort is a plain key so it never
        # steals a letter typed into the note field.
        Binding("escape", "emergency_stop", "E-STOP", priority=True),
        # Ctrl-C (a key in the terminal's raw mode, not a signal) stops too, then asks.
        Binding("ctrl+c", "interrupt", "E-STOP and quit?", show=False, priority=True),
        Binding("a", "abort", "Abort"),
        Binding("r", "resume", "Resume"),
        # The tab titles name F1-F3; the footer keeps room for the safety keys.
        Binding("f1", "show_tab('collect')", "Collect", show=False),
        Binding("f2", "show_tab('trials')", "Trials", show=False),
        Binding("f3", "show_tab('results')", "Results", show=False),
        # Quit answers on every screen and dialog, also while a text field has the keyboard.
        Binding("ctrl+q", "quit", "Quit", show=False, priority=True),
        Binding("ctrl+o", "choose_model", "Classifier", show=False),
    ]

    def __init__(self, engine: Engine | None = None, config: Mapping | None = None,
                 options: StationOptions | None = None,
                 on_start: Callable[["StationApp"], None] | None = None, rig=None,
                 control: RunControl | None = None) -> None:
        super().__init__()
        self.engine: Engine | None = None
        # The rig and its run control are known before the session is: status, plot
        # and the E-STOP work from the start (the bootstrap runs on the same control).
        self.rig = rig if rig is not None else getattr(engine, "rig", None)
        self.control = control or getattr(engine, "control", None) or \
            (RunControl(self.rig) if self.rig is not None else None)
        self.config = config or {}
        self.options = options or StationOptions()
        self._on_start = on_start
        self._unsubscribe: list[Callable[[], None]] = []
        self._station_closing = threading.Event()
        self.plot_frames = 0            # plot refreshes done (the benchmark reads it)
        self._pending_engine = engine
        self._stop_message: str | None = None
        self._exit_asked: int | None = None   # a signal's exit code, asked for from another thread

    # ------------------------------------------------------------ layout

    def compose(self) -> ComposeResult:
        yield Header(show_clock=True)
        yield StatusPanel(id="status")
        yield Static("", id="pause-banner")
        yield ReskinPlot(id="plot")
        with TabbedContent(initial="collect"):
            with TabPane("Collect (F1)", id="collect"):
                yield CollectPane(id="collect-pane")
            with TabPane("Trials (F2)", id="trials"):
                yield TrialsPane(id="trials-pane")
            with TabPane("Results (F3)", id="results"):
                yield ResultsPane(id="results-pane")
        yield Footer()

    def on_mount(self) -> None:
        # Kept by reference: while a dialog is open, app.query_one would search the dialog.
        self.status_panel = self.query_one(StatusPanel)
        self.plot = self.query_one(ReskinPlot)
        self.banner = self.query_one("#pause-banner", Static)
        self.tabs = self.query_one(TabbedContent)
        self.collect_pane = self.query_one(CollectPane)
        self.trials_pane = self.query_one(TrialsPane)
        self.results_pane = self.query_one(ResultsPane)
        self._fit_plot(self.size.height)
        # Tabs switch with F1-F3 or a click; the keyboard always stays in a pane.
        self.tabs.query_one(Tabs).can_focus = False
        self.collect_pane.focus_main()
        self.set_interval(1.0 / max(self.options.plot_hz, 1.0), self._refresh_plot)
        self._poll_status()
        if self.control is not None:
            self._unsubscribe.append(self.control.subscribe(self._engine_callback))
        if self._pending_engine is not None:
            self.attach_engine(self._pending_engine)
            self._pending_engine = None
        if self._exit_asked is not None:        # a signal arrived while the app was starting
            self.exit(return_code=self._exit_asked)
            return
        if self._on_start is not None:
            self._on_start(self)

    def attach_engine(self, engine: Engine) -> None:
        """Connect the UI to an engine (after the session was chosen)."""
        if self.engine is not None:
            self._unsubscribe.pop()()
        self.engine = engine
        self.rig = engine.rig
        if engine.control is not self.control:   # an engine on a control of its own
            for unsubscribe in self._unsubscribe:
                unsubscribe()
            self.control = engine.control
            self._unsubscribe = [self.control.subscribe(self._engine_callback)]
        self._unsubscribe.append(engine.subscribe(self._engine_callback))
        self.sub_title = self.session_id
        for pane in self._panes():
            pane.engine_attached(engine)

    def on_resize(self, event) -> None:
        self._fit_plot(event.size.height)

    def _fit_plot(self, screen_height: int) -> None:
        # The tabs keep their room: the full plot from 45 rows, the 5-row per-chip plot from
        # 30 (120x40 then shows all 10 attempts of a trial), none below (80x24: the status line
        # still gives the skin's rate).
        plot = getattr(self, "plot", None)
        if plot is not None:
            plot.styles.height = 16 if screen_height >= 45 else 6
            plot.display = screen_height >= 30
        self.set_class(screen_height < 30, "-small")

    def _panes(self):
        return [self.collect_pane, self.trials_pane, self.results_pane]

    @property
    def session_id(self) -> str:
        return self.engine.session_id if self.engine is not None else ""

    # ------------------------------------------------------------ engine events

    def _engine_callback(self, event: EngineEvent) -> None:
        # Runs in whichever thread emitted; post_message is thread-safe and non-blocking.
        for target in (self, *self._panes()):
            target.post_message(message_for(event))

    def on_paused(self, message: messages.Paused) -> None:
        text = message.event.message
        self._show_banner(f"PAUSED — {text} Press r when it is back.")
        self.notify(text, title="Run paused", severity="error", timeout=8)

    def on_resumed(self, message: messages.Resumed) -> None:
        self._show_banner(None)
        self.notify("Continuing the run.", title="Resumed")

    def on_emergency_stop(self, message: messages.EmergencyStop) -> None:
        if self._stop_message is None:
            self._stop_message = ("EMERGENCY STOP engaged. Check the robot, then press r to "
                                  "release the stop.")
            self._show_banner(self._stop_message)

    def on_stop_released(self, message: messages.StopReleased) -> None:
        self._stop_message = None
        self._show_banner(None)
        self.notify("Emergency stop released: the robot may move again.", title="Resume")

    def _show_banner(self, text: str | None) -> None:
        banner = self.banner
        if text is None and self.control is not None and self.control.stopped:
            text = self._stop_message or "EMERGENCY STOP engaged: press r to release it."
        banner.update(text or "")
        banner.set_class(bool(text), "-shown")

    # ------------------------------------------------------------ robot worker

    @property
    def robot_busy(self) -> bool:
        """The run control's one busy flag: a robot call runs (or its result is not yet shown)."""
        return self.control is not None and self.control.busy

    def run_robot(self, what: str, fn: Callable[[], Any], *, stopped_ok: bool = False) -> bool:
        """Run a robot-moving engine call in the robot worker thread.

        The robot is claimed here, on the UI thread, and released when the
        result is back. Returns False (and tells the operator) when the robot
        is busy or the emergency stop is engaged. The result or error comes
        back as a :class:`RobotFinished` message.
        """
        try:
            run = self.control.claim(what, stopped_ok=stopped_ok)
        except EngineBusy:
            self.notify(f"The robot is busy; {what} not started.", severity="warning")
            return False
        except EngineStopped:
            self.notify(f"The emergency stop is engaged; {what} not started. "
                        "Check the robot, then press r to release the stop.", severity="warning")
            return False
        self._robot_worker(run, what, fn)
        return True

    @work(thread=True, exclusive=False, group="robot", exit_on_error=False)
    def _robot_worker(self, run: Run, what: str, fn: Callable[[], Any]) -> None:
        self.control.hand_over(run)
        try:
            result = fn()
        except BaseException as exc:  # every failure is shown; none kills the station
            self.post_message(RobotFinished(what, run, error=exc))
        else:
            self.post_message(RobotFinished(what, run, result=result))

    def on_robot_finished(self, message: RobotFinished) -> None:
        self.control.release(message.run)
        if message.error is not None and not isinstance(message.error, (KeyboardInterrupt,)):
            from station.screens.words import operator_message
            self.report_error(f"{message.what[0].upper() + message.what[1:]}: "
                              f"{operator_message(message.error)}")
        for pane in self._panes():
            pane.robot_finished(message)

    def report_error(self, text: str) -> None:
        """An error the operator must see."""
        self.notify(text, title="Error", severity="error", timeout=10)

    # ------------------------------------------------------------ status and plot

    @work(thread=True, exclusive=True, group="status", exit_on_error=False)
    def _poll_status(self) -> None:
        # The next poll starts after the last one finished: polls never pile up.
        worker = get_current_worker()
        while not (self._station_closing.is_set() or worker.is_cancelled):
            try:
                status = self._build_status()
            except Exception as exc:  # show it, keep polling
                status = StationStatus(activity=f"status unavailable: {exc}")
            self.post_message(StatusSnapshot(status))
            self._station_closing.wait(self.options.status_interval_s)

    def _build_status(self) -> StationStatus:
        engine, rig = self.engine, self.rig
        lines = []
        recorder = getattr(rig, "recorder", None)
        for d in (rig.health() if rig is not None else []):
            detail = dict(d.detail)
            if d.name == "reskin" and recorder is not None:
                detail["missed"] = recorder.missed
            lines.append(summarize_daemon(d.name, d.liveness, d.state, detail))
        if engine is None:
            return StationStatus(daemons=lines, activity="starting up…",
                                 log_folder=self.options.log_folder)
        state = engine.state
        activity = {"busy": "robot moving", "awaiting_outcome": "awaiting outcome",
                    "idle": "idle", "stopped": "EMERGENCY STOP", "paused": "paused"}.get(state, state)
        return StationStatus(
            daemons=lines, session=self.session_id, cloth=getattr(engine, "cloth", ""),
            log_folder=self.options.log_folder,
            classifier=(self.options.classifier or "loaded") if engine.model is not None else "",
            activity=activity,
            paused_reason=engine.control.pause_reason)

    def on_status_snapshot(self, message: StatusSnapshot) -> None:
        self.status_panel.show(message.status)

    def _refresh_plot(self) -> None:
        recorder = getattr(self.rig, "recorder", None)
        if recorder is None:
            return
        readings = recent_readings(recorder, PLOT_SECONDS)
        if len(readings) == 0:
            return
        self.plot.show_readings(readings)
        self.plot_frames += 1

    # ------------------------------------------------------------ app-level actions

    def action_show_tab(self, tab: str) -> None:
        self.tabs.active = tab
        pane = {"collect": self.collect_pane, "trials": self.trials_pane,
                "results": self.results_pane}[tab]
        pane.focus_main()

    def on_tabbed_content_tab_activated(self, event: TabbedContent.TabActivated) -> None:
        # Focus whatever tab is active *now*: a late event for an earlier tab must
        # not pull the keyboard back to it.
        self.call_after_refresh(self._focus_active_pane)

    def _focus_active_pane(self) -> None:
        pane = {"collect": self.collect_pane, "trials": self.trials_pane,
                "results": self.results_pane}.get(self.tabs.active)
        if pane is not None and len(self.screen_stack) == 1:
            pane.focus_main()

    def action_emergency_stop(self) -> None:
        """Stop the arm and open the gripper, whatever is happening (any screen)."""
        # Close any dialog first (its callback sees "cancelled"): the panic key must
        # never be swallowed by one. A running bootstrap stays: it shows its own end.
        while len(self.screen_stack) > 1 and not getattr(self.screen, "keeps_on_stop", False):
            self.screen.dismiss(None)
        if self.control is None:
            return
        try:
            # the one control: it cuts short whatever runs, the bootstrap's episodes too
            self.control.emergency_stop("operator pressed E-STOP")
        except (RigError, EngineError, OSError) as exc:
            self._stop_message = (f"EMERGENCY STOP engaged, but not every device confirmed: {exc}. "
                                  "If anything still moves, use the robot's hardware stop. "
                                  "r releases the stop.")
            self.report_error(f"Emergency stop: {exc}. Use the robot's hardware stop if anything moves.")
        else:
            self._stop_message = ("EMERGENCY STOP engaged: arm stopped, gripper opened. "
                                  "Check the robot, then press r to release the stop.")
            self.notify("Arm stopped, gripper opened.", title="EMERGENCY STOP", severity="error")
        self._show_banner(self._stop_message)

    def action_abort(self) -> None:
        """Stop a batch of episodes after the current one, or abort the current trial (asks
        first: the trial will not count; Esc is the key that stops the robot at once)."""
        if self.engine is None:
            return
        if self.collect_pane.batch_running:
            self.collect_pane.stop_batch()
            return
        trial = self.engine.experiments.current_trial
        if trial is None:
            self.notify("Nothing to abort.", severity="warning")
            return
        what = ("its attempts are done and it waits for its outcome"
                if trial.state == "awaiting_outcome" else "it is running")
        question = (f"Abort trial {trial.number}? {what[0].upper() + what[1:]}. An aborted trial "
                    "does not count; a make-up trial of the same (sealed) method comes later.\n"
                    "To stop the robot at once, press Esc instead.")

        def answered(yes) -> None:
            if not yes:
                return
            try:
                self.engine.experiments.abort_trial("operator")
            except Exception as exc:
                self.report_error(str(exc))
                return
            self.notify(f"Trial {trial.number} aborted; a make-up comes later.", title="Abort",
                        severity="warning")

        from station.screens.confirm import ConfirmScreen
        self.push_screen(ConfirmScreen("Abort this trial?", question, "Abort the trial"), answered)

    #: Set by the start-up (``launch.StationStartup.choose_model``): the classifier dialog.
    choose_model = None

    def action_choose_model(self) -> None:
        """ctrl+o: which classifier is loaded; load another, or bootstrap one (simulator)."""
        if self.choose_model is None:
            self.notify("The classifier is chosen at start-up here (--model).", severity="warning")
            return
        self.choose_model()

    def action_resume(self) -> None:
        """Release the emergency stop, or continue a paused run once its daemon is back."""
        control = self.control
        if control is None:
            return
        if control.stopped:
            # Recovering the arm is a command: it runs in the robot worker.
            self.run_robot(RELEASE_STOP, control.clear_stop, stopped_ok=True)
            return
        if control.paused:
            daemon = control.pause_source
            liveness = {d.name: d.liveness for d in control.rig.health()}
            if liveness.get(daemon, "alive") != "alive":
                self.notify(f"{daemon} is still {liveness[daemon]}; nothing moves until it is back.",
                            title="Still paused", severity="error")
                return
            try:
                control.continue_run()
            except Exception as exc:
                self.report_error(f"Continue: {exc}")
            return
        self.notify("Nothing to resume.", severity="information")

    def action_interrupt(self) -> None:
        """Ctrl-C: the emergency stop, then the question whether to quit."""
        self.action_emergency_stop()
        if not isinstance(self.screen, QuitScreen):
            self.push_screen(QuitScreen(), lambda quit: quit and self.exit(return_code=130))

    # ------------------------------------------------------------ shutdown

    def request_exit(self, return_code: int) -> None:
        """Exit with ``return_code`` from any thread (a signal's E-STOP path has run)."""
        self._exit_asked = return_code
        try:
            self.call_from_thread(self.exit, return_code=return_code)
        except RuntimeError:   # not running yet (on_mount exits) or no longer
            pass

    async def action_quit(self) -> None:
        if self.robot_busy:
            # Leave the robot safe: stop and open, then quit.
            try:
                self.control.emergency_stop("station closed")
            except Exception:
                pass
        self._station_closing.set()
        self.exit()

    def on_unmount(self) -> None:
        self._station_closing.set()
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        if self.control is not None:
            # a robot call still running (or paused) ends with the station: its worker
            # thread must not be left waiting for a continue that will never come
            self.control.cancel("the station closed")


def make_app(config: Mapping | None = None, *, engine: Engine | None = None, rig=None,
             control: RunControl | None = None, log_folder: str | Path = "",
             classifier: str = "", status_interval_s: float = 0.25, plot_hz: float = 10.0,
             on_start: Callable[[StationApp], None] | None = None) -> StationApp:
    """Build the operator station.

    Parameters
    ----------
    config : mapping, optional
        The station config (``hw_daemons.config.Config`` or a dict).
    engine : Engine, optional
        An engine with its rig and session; without one, ``on_start`` must
        attach one (e.g. after the resume prompt) with ``app.attach_engine``.
    rig : Rig, optional
        The rig before an engine exists (status and live plot during start-up).
    control : RunControl, optional
        The rig's run control (the busy flag and the E-STOP) before an engine
        exists; the engine's by default, else a new one on ``rig``.
    log_folder, classifier : str
        Shown in the status panel.
    status_interval_s, plot_hz : float
        How often the status is polled and the live plot redrawn.
    on_start : callable, optional
        Called with the app once it is mounted (the launcher's session and
        classifier prompts).
    """
    options = StationOptions(log_folder=str(log_folder), classifier=classifier,
                             status_interval_s=status_interval_s, plot_hz=plot_hz)
    return StationApp(engine=engine, config=config, options=options, on_start=on_start, rig=rig,
                      control=control)
