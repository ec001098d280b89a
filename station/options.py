"""Command-line options of ``singulate demo``, ``singulate station`` (UI, ``--headless``,
``--study``) and ``.venv/bin/python -m station.study``, each defined once.

Each group is a parent parser (``argparse`` ``parents=``), so a verb takes
the groups it needs and no option is defined twice; ``normalize`` gives the
parsed values one meaning for every runner.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from hw_daemons.world.cloth import CLOTHS
from analysis.vocabulary import IMAGE, METHODS
from station.policies import TACTILE_METHODS


def session_options() -> argparse.ArgumentParser:
    """Where the config, logs and models are; which session; who and which cloth."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("session")
    g.add_argument("--config", default=None, metavar="TOML",
                   help="config file (defaults for every key in hw_daemons/default_config.toml)")
    g.add_argument("--base-port", type=_port, default=None, metavar="PORT",
                   help="first TCP port of the daemons (default: the config's network.base_port; "
                        "the demo starts its daemons there)")
    g.add_argument("--logs", default=None, metavar="DIR",
                   help="folder of session logs (default: ./logs; a --study stays in memory "
                        "unless given)")
    g.add_argument("--models", default="models", metavar="DIR",
                   help="folder of trained classifiers (default: ./models)")
    g.add_argument("--model", type=Path, default=None, metavar="FILE",
                   help="classifier file (default: the newest in --models; in the simulator one is "
                        "trained on simulated episodes if none exists)")
    g.add_argument("--image-model", type=Path, default=None, metavar="FILE",
                   help="image classifier file for the image methods (default: the newest "
                        "*.safetensors in --models; a --study in the simulator trains one if none exists)")
    g.add_argument("--image-precision", choices=["auto", "float32", "bf16"], default="auto",
                   help="how the image classifier predicts: bf16 is 4x faster on a CPU with AMX / "
                        "AVX-512 BF16 and is used only when the model's check frames get the same "
                        "classes as in float32; auto (default) = bf16 where the CPU or GPU has it, "
                        "else float32; said in one line at start")
    g.add_argument("--session", default=None, metavar="NAME",
                   help="resume this session (or start it under this name); without it the "
                        "station offers to resume the last one")
    g.add_argument("--cloth", nargs="+", default=None, metavar="NAME",
                   help=f"cloth of a new session ({', '.join(CLOTHS)}); --headless and --study "
                        "take several and run one experiment each")
    g.add_argument("--operator", default=None, metavar="NAME",
                   help="operator's name written in a new session's log (default: $USER; "
                        "'headless' for runs without the UI)")
    return p


def demo_options() -> argparse.ArgumentParser:
    """The simulated daemons ``singulate demo`` starts."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("simulated daemons")
    g.add_argument("--speed", type=float, default=None, metavar="X",
                   help="simulated seconds per real second (default: the config's sim.speed)")
    g.add_argument("--ready-timeout", type=float, default=20.0, metavar="S",
                   help="how long to wait for the daemons to come up (default 20 s)")
    return p


def experiment_options() -> argparse.ArgumentParser:
    """The experiments of ``--headless`` runs and ``--study`` studies."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("headless runs and studies")
    g.add_argument("--auto-judge", action="store_true",
                   help="judge outcomes from the simulator's ground truth (simulator only)")
    g.add_argument("--k", type=int, nargs="+", default=None, choices=[1, 2],
                   help="target layers; several run one experiment each (default 1; 1 2 with --preset)")
    g.add_argument("--methods", nargs="+", default=None, metavar="METHOD",
                   help="methods (default: " + " ".join(TACTILE_METHODS) + "; the image methods "
                        + " ".join(m for m in METHODS if m in IMAGE) + " need the camera and an "
                        "image classifier)")
    g.add_argument("--preset", choices=["paper"], default=None,
                   help="--study: the paper's plan: the five methods on the gray towel, "
                        "Feedback-Image vs Feedback-Tactile on the white towel and the patterned "
                        "cloth, for k = 1 and 2 (--k narrows it)")
    g.add_argument("--trials", type=int, default=None,
                   help="trials per method (default 10 headless, 100 in a study)")
    g.add_argument("--seed", type=int, default=None,
                   help="schedule seed (default: drawn and logged)")
    g.add_argument("--pause-timeout", type=float, default=30.0,
                   help="seconds to wait for a daemon that stopped answering before giving up")
    g.add_argument("--workers", type=int, default=1,
                   help="--study: run the conditions in this many processes (default 1)")
    g.add_argument("--format", default="terminal", choices=["terminal", "markdown", "csv", "latex"],
                   help="format of the results table")
    g.add_argument("--json", action="store_true", help="print the results as JSON")
    return p


def _port(text: str) -> int:
    """An argparse ``type``: a TCP port 1-65535 (the daemons use the next 9 too)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 1 <= port <= 65535 - 9:
        raise argparse.ArgumentTypeError(f"must be 1..{65535 - 9} (the daemons use it and the "
                                         f"next 9), got {port}")
    return port


def normalize(args, *, operator: str, logs: Path | None = Path("logs")) -> argparse.Namespace:
    """One meaning for every runner: cloths a list, paths as ``Path``, the operator named.

    ``operator`` and ``logs`` are the runner's defaults when none was given.
    """
    # what was given, before the defaults fill in (a --preset sets cloths and methods itself)
    args.given = {name for name in ("cloth", "k", "methods") if getattr(args, name, None) is not None}
    args.cloth = list(args.cloth) if args.cloth else ["gray_towel"]
    if hasattr(args, "k"):
        args.k = list(args.k) if args.k else [1]
        args.methods = list(args.methods) if args.methods else list(TACTILE_METHODS)
    args.models = Path(args.models or "models")
    args.logs = logs if args.logs is None else Path(args.logs)
    args.operator = args.operator or operator
    return args


def user_name() -> str:
    """The operator's default name in the station: the login name."""
    import getpass

    try:
        return os.environ.get("USER") or getpass.getuser()
    except Exception:     # no name for this uid
        return "unknown"
