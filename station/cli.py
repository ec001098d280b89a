"""The singulate command: one entry point for the whole lab.

    singulate demo                 simulated daemons + the operator station
    singulate station              the station, connected to running daemons
    singulate daemons --sim        the daemons, headless (--config robot.toml on the robot PC)
    singulate status | tap | call  look inside the running daemons
    singulate analysis VERB        logs -> classifiers -> tables and plots
"""

from __future__ import annotations

import argparse
import importlib
import sys

from analysis.cli import EXTRA_OF as ANALYSIS_EXTRAS  # stdlib only: safe on a base install
from hw_daemons import cli as hw


def _station_parsers(sub, chosen: str | None) -> None:
    """``demo`` and ``station`` take their options from ``station.options`` (imported only when chosen)."""
    options = _optional("station.options") if chosen in ("demo", "station") else None
    demo_parents = [options.session_options(), options.demo_options()] if options else []
    station_parents = [options.session_options(), options.experiment_options()] if options else []
    demo = sub.add_parser("demo", help="start the simulated daemons and the operator station",
                          description="Start the simulated lab (daemons as processes) and the operator station.",
                          parents=demo_parents)
    demo.set_defaults(_run=lambda a: _launch("run_demo", a))
    station = sub.add_parser("station", help="the operator station, connected to running daemons",
                             description="The operator station. --headless runs an experiment without the UI.",
                             parents=station_parents)
    station.set_defaults(_run=_run_station)
    if options is not None:
        station.add_argument("--headless", action="store_true", help="run an experiment without the UI")
        station.add_argument("--study", action="store_true",
                             help="in-process simulated study: no daemons, many trials fast")


#: Packages outside the base install (the robot PC's daemons), and the extra that brings each.
EXTRA_OF = {**ANALYSIS_EXTRAS, "textual": "station", "rich": "station"}


def _optional(module: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:
            return None
        top = (exc.name or "").split(".")[0]
        if top in EXTRA_OF:   # a base install (the robot PC's): say what to install, not a traceback
            raise SystemExit(f"singulate: {module.split('.')[0]} needs {top}, which this install lacks: "
                             f"pip install -e '.[{EXTRA_OF[top]}]'") from None
        raise


def _require_station(ui: bool = True) -> None:
    """The station's packages, checked before anything starts (demo would start daemons first)."""
    import importlib.util

    for top in ("textual",) * ui + ("sklearn", "skops", "scipy"):
        try:
            found = importlib.util.find_spec(top) is not None
        except (ModuleNotFoundError, ValueError):
            found = False
        if not found:
            raise SystemExit(f"singulate: the station needs {top}, which this install lacks: "
                             f"pip install -e '.[{EXTRA_OF[top]}]'")


def _station_module(name: str):
    """The station module ``name`` (None when this build lacks it), for a process that runs the
    station: from here on its freed frames and kNN blocks go back to the system (station.memory)."""
    from station.memory import start_returning_free_memory

    start_returning_free_memory()
    return _optional(name)


def _launch(fn: str, args) -> int:
    _require_station()
    launch = _station_module("station.launch")
    if launch is None:
        print("singulate: the operator station is not part of this build", file=sys.stderr)
        return 2
    return int(getattr(launch, fn)(args) or 0)


def _run_station(args) -> int:
    study = getattr(args, "study", False)
    headless = study or getattr(args, "headless", False)
    _require_station(ui=not headless)
    if headless:
        mod = _station_module("station.study" if study else "station.headless")
        if mod is None:
            print("singulate station: headless runs are not part of this build", file=sys.stderr)
            return 2
        return int(mod.run(args) or 0)
    return _launch("run_station", args)


class _Parser(argparse.ArgumentParser):
    """argparse, with a bad argument reported in one line (the usage is one ``--help`` away);
    the verbs' parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see --help)\n")


def build_parser(chosen: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="singulate", description=__doc__.split("\n\n")[0],
                     epilog="Each verb has --help.")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    _station_parsers(sub, chosen)
    for name, help_, add, run in (
        ("daemons", "run the device daemons headless (simulated with --sim)", hw.add_daemons_arguments, hw.run_daemons),
        ("status", "every daemon's heartbeat in one table", hw.add_status_arguments, hw.run_status),
        ("tap", "print a stream's messages, or its rate with --rate", hw.add_tap_arguments, hw.run_tap),
        ("call", "send one command to a daemon and print the reply", hw.add_call_arguments, hw.run_call),
    ):
        p = sub.add_parser(name, help=help_, description=help_, parents=[hw.CONFIG])
        add(p)
        p.set_defaults(_run=run)
    from hw_daemons import auth

    keys = sub.add_parser("keys", help="make CurveZMQ key pairs and the allow-list for links between machines",
                          description="Make the daemons' key pair, a client key pair and the allow-list of"
                                      " client keys (see README.md, 'Two machines').")
    auth.add_keys_arguments(keys)
    keys.set_defaults(_run=auth.run_keys)
    sub.add_parser("analysis", help="offline analysis: import, train, cv, tables, plot, summary",
                   add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "analysis":  # analysis owns its own parser (and never imports Textual)
        from analysis.cli import main as analysis_main

        return analysis_main(argv[1:])
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
