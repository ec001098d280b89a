"""Start the operator station: ``singulate demo`` and ``singulate station``.

``singulate demo`` starts the simulated daemons as a child process
(``singulate daemons --sim --config ... --parent-pid``), waits until they
answer, runs the station against them and stops them on exit; they also stop
by themselves when the demo dies (SIGKILL included), and a next demo cleans
up what a killed one left. ``singulate station`` connects to daemons that
already run (the robot PC). Both build the same engine and app, so every
screen behaves the same against the simulated world and the robot.

SIGINT, SIGTERM and SIGHUP take the E-STOP path (``station.interrupts``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from station.interrupts import Interrupts, stop_the_robot
from station.options import normalize, user_name

#: The demo's temporary folder: the prefix, then the demo's pid (a next demo removes
#: the folders of demos that are gone).
DEMO_DIR_PREFIX = "singulate-demo-"


# -- the simulated daemons as a child process ---------------------------------------

def _singulate_command() -> list[str]:
    """How to run the ``singulate`` CLI from here: the installed script, else the module."""
    script = Path(sys.executable).with_name("singulate")
    if script.exists():
        return [str(script)]
    found = shutil.which("singulate")
    if found:
        return [found]
    return [sys.executable, "-c", "import sys; from station.cli import main; sys.exit(main())"]


def write_demo_config(path: Path, base_config: str | None, speed: float | None,
                      base_port: int | None) -> Path:
    """Write the config the demo's daemons and station share: the user's file plus overrides.

    Only ``[network] base_port`` and ``[sim] speed`` are overridden; every other
    key comes from ``base_config`` (or the defaults). A bad value is a
    ``ConfigError`` naming the user's file or the command line, not the demo's copy.
    """
    import tomllib

    import tomli_w

    from hw_daemons.config import load_config

    data: dict = {}
    checked = load_config(base_config, sim=True)
    for key, value in (("network.base_port", base_port), ("sim.speed", speed)):
        if value is not None:
            checked.set(key, value)
    if base_config:
        with open(base_config, "rb") as f:
            data = tomllib.load(f)
    if base_port is not None:
        data.setdefault("network", {})["base_port"] = int(base_port)
    if speed is not None:
        data.setdefault("sim", {})["speed"] = float(speed)
    path.write_text(tomli_w.dumps(data))
    return path


class DaemonProcess:
    """The simulated daemons (``singulate daemons --sim``) running as a child process.

    They watch this process (``--parent-pid``) and stop, halting the arm and
    freeing their ports, when it is gone, however it died.

    Parameters
    ----------
    config_path : Path
        The config file both the daemons and the station read (only at start).
    log_path : Path, optional
        Where the daemons' stdout/stderr go (they must not draw over the UI).
    base_port : int, optional
        Their first port: a note of who holds it (``leftover_file``) lets a
        next demo stop daemons a killed demo left behind.
    """

    def __init__(self, config_path: Path, log_path: Path | None = None,
                 base_port: int | None = None):
        self.config_path = Path(config_path)
        self.log_path = log_path
        self.base_port = base_port
        self.proc: subprocess.Popen | None = None
        self._log_file = None

    def start(self) -> "DaemonProcess":
        cmd = _singulate_command() + ["daemons", "--sim", "--config", str(self.config_path),
                                      "--parent-pid", str(os.getpid())]
        if self.log_path is not None:
            self._log_file = open(self.log_path, "ab")
        out = self._log_file or subprocess.DEVNULL
        # Own process group: Ctrl-C in the terminal reaches the station, which then
        # stops the daemons in order, instead of killing both at once.
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                                     start_new_session=True)
        if self.base_port is not None:
            leftover_file(self.base_port).write_text(json.dumps(
                {"pid": self.proc.pid, "parent": os.getpid(), "base_port": self.base_port}))
        return self

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        """Ask the daemons to stop (SIGTERM), kill them if they don't within ``timeout``."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signal.SIGTERM)
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        if self.base_port is not None:
            leftover_file(self.base_port).unlink(missing_ok=True)
        return self.proc.returncode

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def leftover_file(base_port: int) -> Path:
    """Where a demo notes the pid of the daemons on ``base_port`` (in the system's temp folder)."""
    return Path(tempfile.gettempdir()) / f"singulate-demo-daemons-{int(base_port)}.json"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _is_demo_daemons(pid: int) -> bool:
    """Whether ``pid`` runs ``singulate daemons ... --parent-pid`` (checked in /proc, so a
    reused pid is never killed)."""
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"daemons" in args and b"--parent-pid" in args


def clean_leftovers(base_port: int, timeout: float = 5.0) -> list[str]:
    """Clean what a killed demo left: daemons still holding ``base_port``'s ports, and the
    temporary folders of demos that are gone. Returns what was done, one line each.

    Raises ``RuntimeError`` when a running demo owns these ports.
    """
    done = []
    note = leftover_file(base_port)
    try:
        held = json.loads(note.read_text())
    except (OSError, ValueError):
        held = None
    if isinstance(held, dict) and isinstance(held.get("pid"), int):
        pid, parent = held["pid"], held.get("parent")
        if isinstance(parent, int) and parent != os.getpid() and _alive(parent) \
                and _alive(pid) and _is_demo_daemons(pid):
            raise RuntimeError(f"another singulate demo (pid {parent}) runs its daemons on port "
                               f"{base_port}; stop it, or give --base-port")
        if _alive(pid) and _is_demo_daemons(pid):
            os.kill(pid, signal.SIGTERM)
            deadline = time.monotonic() + timeout
            while _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
            done.append(f"stopped the daemons (pid {pid}) a killed demo left on port {base_port}")
        note.unlink(missing_ok=True)
    for folder in Path(tempfile.gettempdir()).glob(f"{DEMO_DIR_PREFIX}*-*"):
        pid_text = folder.name[len(DEMO_DIR_PREFIX):].split("-", 1)[0]
        if folder.is_dir() and pid_text.isdigit() and not _alive(int(pid_text)):
            shutil.rmtree(folder, ignore_errors=True)
            done.append(f"removed {folder}, left by a demo that is gone")
    return done


# -- the session and the classifier, chosen inside the running station --------------

def _session_dirs(logs_dir: Path) -> list[Path]:
    """Operator sessions under ``logs_dir``, newest first (bootstrap sessions left out)."""
    from analysis.logs import LOG_FILE

    if not logs_dir.is_dir():
        return []
    dirs = [d for d in logs_dir.iterdir()
            if d.is_dir() and (d / LOG_FILE).is_file() and not d.name.startswith("bootstrap")]
    return sorted(dirs, key=lambda d: (d / LOG_FILE).stat().st_mtime, reverse=True)


def describe_session(session_dir: Path) -> str:
    """One line about a session for the resume prompt: cloth, episodes, trials."""
    from analysis.logs import read_session

    session = read_session(session_dir)
    kinds = [r.get("type") for r in session.records]
    first = session.meta
    def n(count: int, what: str) -> str:
        return f"{count} {what}" + ("" if count == 1 else "s")
    who = first.get("operator") or "?"
    return (f"cloth {first.get('cloth', '?')}, operator: {who}; {n(kinds.count('episode'), 'episode')}, "
            f"{n(kinds.count('trial_start'), 'trial')} started, {kinds.count('outcome')} with an outcome")


class StationStartup:
    """What the station does once it is on screen: daemons, classifier, session.

    1. wait for every daemon's heartbeat (the status panel shows who is missing);
    2. load the classifier from ``models_dir``; if there is none and this is the
       simulator, offer to collect a short simulated training set and train one
       (the engine's bootstrap, with progress);
    3. open the session: ``--session NAME`` resumes it (or starts it under that
       name); otherwise the newest session is offered for resuming;
    4. attach the engine and say what was done.

    The rig is built by the caller; the engine is created here, on the app's
    run control (which the bootstrap uses too, so the E-STOP reaches it).
    """

    def __init__(self, rig, config, *, logs_dir: str | Path, models_dir: str | Path,
                 session: str | None = None, cloth: str | None = None, operator: str = "",
                 n_per_label: int = 8, ready_timeout: float = 20.0,
                 model_path: str | Path | None = None, image_model_path: str | Path | None = None,
                 image_precision: str = "auto", image_config=None, image_n_per_label: int | None = None):
        self.rig, self.config = rig, config
        self.logs_dir, self.models_dir = Path(logs_dir), Path(models_dir)
        self.session, self.cloth, self.operator = session, cloth, operator
        self.n_per_label = n_per_label
        self.ready_timeout = ready_timeout
        self.model = None
        self.model_name = ""
        self.model_path = None if model_path is None else Path(model_path)
        # the image methods' classifier (ctrl+o lists it too); None until one is loaded
        self.image_model = None
        self.image_model_name = ""
        self.image_model_path = None if image_model_path is None else Path(image_model_path)
        self.image_precision = image_precision      # --image-precision
        self.image_config = image_config            # the image bootstrap's training (None: its budget)
        from station.bootstrap import IMAGE_EPISODES_PER_LABEL
        # the image bootstrap's episodes a label: its own budget (as --headless / --study), not the
        # tactile one's n_per_label
        self.image_n_per_label = IMAGE_EPISODES_PER_LABEL if image_n_per_label is None else image_n_per_label
        self.engine = None
        self.said: list[str] = []      # what start-up did, in the operator's words

    def __call__(self, app) -> None:
        self.app = app
        app.choose_model = self.choose_model      # ctrl+o, any time after start-up
        self._wait_for_daemons()

    def _say(self, text: str, severity: str = "information") -> None:
        self.said.append(text)
        self.app.notify(text, severity=severity, timeout=8)

    # 1. daemons --------------------------------------------------------------------
    def _wait_for_daemons(self) -> None:
        def wait():
            return self.rig.wait_ready(self.ready_timeout)

        def done(missing):
            if missing:
                self._say(f"Daemons not answering: {', '.join(missing)}. Start them "
                          "(singulate daemons, on the robot PC) — the status line shows when they are back.",
                          "error")
            elif self.rig.stop_latched():
                self.app.control.found_stopped("the arm's stop is still latched from before")
            self._load_model()

        self.app.run_worker(lambda: self.app.call_from_thread(done, wait()), thread=True,
                            group="startup", exit_on_error=False)

    # 2. classifier -----------------------------------------------------------------
    def _load_model(self) -> None:
        from station.bootstrap import find_model

        self._load_image_model()
        found = self.model_path or find_model(self.models_dir)
        if found is not None:
            if not self._use_model(found) and self.model_path is not None:
                self._say("Choose another classifier with ctrl+o.", "warning")
            self._open_session()
            return
        if not getattr(self.rig, "simulated", False):
            self._say(f"No classifier in {self.models_dir}/: collect and label training episodes, "
                      "then train one (singulate analysis train). Tactile methods wait for it.",
                      "warning")
            self._open_session()
            return
        from station.screens.bootstrap import BootstrapScreen

        self._bootstrap(then=self._open_session)

    def _bootstrap(self, then=None, retrain: bool = False, kind: str = "tactile") -> None:
        """The bootstrap dialog: collect simulated episodes and train the tactile classifier, or
        (``kind="image"``, ctrl+o's ``i``) the image one on the episodes' camera frames."""
        from station.screens.bootstrap import BootstrapScreen

        def run(progress):
            from station.bootstrap import ensure_image_model, ensure_model
            if kind == "image":
                return ensure_image_model(self.rig, self.logs_dir, self.models_dir, progress,
                                          n_per_label=self.image_n_per_label, control=self.app.control,
                                          retrain=retrain, config=self.image_config,
                                          precision=self.image_precision)
            return ensure_model(self.rig, self.logs_dir, self.models_dir, progress,
                                n_per_label=self.n_per_label, control=self.app.control,
                                retrain=retrain)

        def finished(model) -> None:
            screen_report = getattr(self, "_bootstrap_screen", None)
            report = getattr(screen_report, "report", None)
            name = Path(getattr(report, "model_path", "") or "").name or "bootstrap"
            if model is not None and kind == "image":
                self._set_image_model(model, name)
                # a poor model is loaded (the operator may try it) but said as a warning
                self._say(getattr(report, "message", "") or "Image classifier trained.",
                          "warning" if getattr(report, "poor", False) else "information")
            elif model is not None:
                self._set_model(model, name)
                self._say(getattr(report, "message", "") or "Classifier trained.")
            elif kind == "image":
                self._say("No image classifier: the image methods wait for one (ctrl+o loads a "
                          "model or bootstraps again).", "warning")
            else:
                self._say("No classifier: Collect works; the tactile methods need one "
                          "(ctrl+o loads a model or bootstraps again).", "warning")
            if then is not None:
                then()

        if kind == "image":
            c = self.image_config
            self._bootstrap_screen = BootstrapScreen(run, str(self.models_dir), self.image_n_per_label, kind,
                                                     training=None if c is None else (c.size, c.epochs))
        else:
            self._bootstrap_screen = BootstrapScreen(run, str(self.models_dir), self.n_per_label, kind)
        self.app.push_screen(self._bootstrap_screen, finished)

    def _load_image_model(self) -> None:
        """The image classifier: ``--image-model``, else the newest in the models folder; none is
        fine (the image methods are refused until one is loaded, ctrl+o)."""
        from station.bootstrap import find_image_model

        found = self.image_model_path or find_image_model(self.models_dir)
        if found is not None:
            self._use_model(found)
        elif getattr(self.rig, "has_camera", False):
            self._say(f"No image classifier in {self.models_dir}/: the image methods wait for one "
                      "(singulate analysis train-image; ctrl+o loads it).")

    def _use_model(self, path: Path) -> bool:
        """Load the model file (tactile or image, by its kind) and say which it is; False (and
        why) when it cannot be loaded."""
        from station.bootstrap import describe_image_model, describe_model, load_any_model

        try:
            kind, model = load_any_model(path, self.image_precision)
        except Exception as exc:
            self._say(f"Classifier {path} could not be loaded: {exc}", "error")
            return False
        if kind == "image":
            self._set_image_model(model, path.name)
            self._say(f"Image classifier loaded: {describe_image_model(path, model)}")
            return True
        self._set_model(model, path.name)
        self._say(f"Classifier loaded: {describe_model(path, model)}")
        return True

    def _classifiers(self) -> str:
        """What the status line shows: the tactile model's file, and the image model's."""
        return self.model_name + (f"; image: {self.image_model_name}" if self.image_model_name else "")

    def _set_model(self, model, name: str) -> None:
        self.model, self.model_name = model, name
        self.app.options.classifier = self._classifiers()
        if self.engine is not None:
            self.engine.model = model

    def _set_image_model(self, model, name: str) -> None:
        self.image_model, self.image_model_name = model, name
        self.app.options.classifier = self._classifiers()
        if self.engine is not None:
            self.engine.image_model = model

    def choose_model(self) -> None:
        """The classifier dialog (ctrl+o): the model files newest first with what they are;
        load one, or (simulator) bootstrap a new one."""
        from station.bootstrap import (describe_image_model, describe_model, image_model_files,
                                       is_image_model, load_any_model, model_files)
        from station.screens.model import ModelScreen

        trial = self.engine.experiments.current_trial if self.engine is not None else None
        if trial is not None:
            self.app.notify("Finish or abort the current trial before changing the classifier.",
                            severity="warning")
            return
        listed = []
        for path in model_files(self.models_dir) + image_model_files(self.models_dir):
            try:
                if is_image_model(path):        # its metadata says enough; loading it runs its check
                    listed.append((path, describe_image_model(path)))
                    continue
                kind, model = load_any_model(path)
                listed.append((path, describe_model(path, model)))
            except Exception as exc:
                listed.append((path, f"{path.name}: cannot be loaded ({exc})"))

        def chosen(answer) -> None:
            if answer is None:
                return
            what, path = answer
            if what == "load":
                self._use_model(path)
            else:
                self._bootstrap(retrain=True, kind="image" if what == "bootstrap-image" else "tactile")

        simulated = bool(getattr(self.rig, "simulated", False))
        self.app.push_screen(ModelScreen(listed, self._classifiers(), simulated, str(self.models_dir),
                                         can_bootstrap_image=simulated and bool(
                                             getattr(self.rig, "has_camera", False))), chosen)

    # 3. session ----------------------------------------------------------------------
    def _open_session(self) -> None:
        if self.session:
            self._attach(self.logs_dir / self.session, resume=(self.logs_dir / self.session).is_dir())
            return
        previous = _session_dirs(self.logs_dir)
        if not previous:
            self._attach(None, resume=False)
            return
        from station.screens.resume import ResumeScreen

        last = previous[0]
        try:
            summary = describe_session(last)
        except Exception as exc:
            summary = f"(could not read it: {exc})"
        self.app.push_screen(ResumeScreen(last.name, summary),
                             lambda resume: self._attach(last if resume else None, bool(resume)))

    def _attach(self, session_dir: Path | None, resume: bool) -> None:
        from station.engine import Engine

        config, control = self.config, self.app.control
        try:
            if resume and session_dir is not None:
                engine = Engine.resume(session_dir, self.rig, config=config, model=self.model,
                                       image_model=self.image_model, control=control)
                self._say(f"Resumed session {session_dir.name}.")
            else:
                engine = Engine.create(self.logs_dir, self.rig, cloth=self.cloth or "gray_towel",
                                       operator=self.operator, config=config, model=self.model,
                                       image_model=self.image_model,
                                       session_id=session_dir.name if session_dir else None,
                                       control=control)
                self._say(f"New session {engine.session_id} in {self.logs_dir}/.")
        except Exception as exc:
            self.app.report_error(f"Could not open the session: {exc}")
            return
        self.engine = engine
        self.app.options.classifier = self._classifiers()
        self.app.options.log_folder = str(Path(engine.log.path))
        self.app.attach_engine(engine)


# -- the two entry points --------------------------------------------------------------

def _load_config(path: str | None, sim: bool = False):
    from hw_daemons.config import load_config
    return load_config(path, sim=sim)


def _run_app(config, args, rig, ready_timeout: float, interrupts: Interrupts) -> int:
    from station.app import make_app

    startup = StationStartup(rig, config, logs_dir=args.logs, models_dir=args.models,
                             session=args.session, cloth=args.cloth[0], operator=args.operator,
                             ready_timeout=ready_timeout, model_path=args.model,
                             image_model_path=args.image_model, image_precision=args.image_precision)
    app = make_app(config, rig=rig, log_folder=args.logs, on_start=startup)

    def on_signal(name: str) -> None:
        interrupts.problem = stop_the_robot(app.control, name)
        app.request_exit(interrupts.exit_code)
    interrupts.on_signal = on_signal
    try:
        app.run()
    finally:
        if interrupts.received:
            interrupts.done.wait(10.0)   # the stopped run has logged its end
        if startup.engine is not None:
            startup.engine.close()
    if app.return_code not in (None, 0):
        return int(app.return_code)
    return 0


def run_station(args) -> int:
    """``singulate station``: the operator station on daemons that already run."""
    from hw_daemons.config import ConfigError
    from station.rig_daemons import DaemonRig

    normalize(args, operator=user_name())
    try:
        config = _load_config(args.config)
        if args.base_port is not None:
            config.set("network.base_port", args.base_port)
        rig = DaemonRig(config)
    except (ConfigError, ValueError) as exc:   # ValueError: a daemon disabled in the config
        print(f"singulate station: {exc}", file=sys.stderr)
        return 2
    with Interrupts() as interrupts:
        try:
            code = _run_app(config, args, rig, 10.0, interrupts)
        finally:
            rig.close()
    return interrupts.report("singulate station") if interrupts.received else code


def run_demo(args) -> int:
    """``singulate demo``: start the simulated daemons as a child process, then the station.

    The daemons stop when the station exits (also after a signal or an error),
    and by themselves when the demo is killed.
    """
    with Interrupts() as interrupts:
        code = _demo(args, interrupts)
    return interrupts.report("singulate demo") if interrupts.received else code


def _demo(args, interrupts: Interrupts) -> int:
    from hw_daemons.config import ConfigError
    from station.rig_daemons import DaemonRig

    normalize(args, operator=user_name())
    # the folder only holds the daemons' config until they have read it
    workdir = Path(tempfile.mkdtemp(prefix=f"{DEMO_DIR_PREFIX}{os.getpid()}-"))
    try:
        config_path = write_demo_config(workdir / "demo.toml", args.config,
                                        getattr(args, "speed", None), getattr(args, "base_port", None))
        config = _load_config(str(config_path), sim=True)
        base_port = int(config["network.base_port"])
        for line in clean_leftovers(base_port):
            print(f"singulate demo: {line}", file=sys.stderr)
    except (ConfigError, OSError, RuntimeError) as exc:
        shutil.rmtree(workdir, ignore_errors=True)
        print(f"singulate demo: {exc}", file=sys.stderr)
        return 2
    Path(args.logs).mkdir(parents=True, exist_ok=True)
    daemon_log = Path(args.logs) / "demo-daemons.log"
    daemons = DaemonProcess(config_path, log_path=daemon_log, base_port=base_port).start()
    interrupts.at_forced_exit(daemons.stop)
    rig = None
    try:
        print(f"singulate demo: starting the simulated daemons (output in {daemon_log})…",
              file=sys.stderr, flush=True)
        rig = DaemonRig(config, simulated=True)
        missing = rig.wait_ready(args.ready_timeout,
                                 give_up=lambda: not daemons.running or interrupts.received)
        shutil.rmtree(workdir, ignore_errors=True)   # read by now; nothing left after a kill
        if interrupts.received:
            return interrupts.exit_code
        if not daemons.running:
            print(f"singulate demo: the simulated daemons exited (code {daemons.proc.returncode}); "
                  f"see {daemon_log}", file=sys.stderr)
            return 1
        if missing:
            print(f"singulate demo: no heartbeat from {', '.join(missing)} after "
                  f"{args.ready_timeout:g} s; see {daemon_log}", file=sys.stderr)
            return 1
        return _run_app(config, args, rig, args.ready_timeout, interrupts)
    finally:
        if rig is not None:
            rig.close()
        daemons.stop()
        shutil.rmtree(workdir, ignore_errors=True)
