"""``singulate analysis VERB``: logs -> datasets -> classifiers -> tables and plots.

Each verb lives in ``analysis/verbs/<module>.py`` with ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; they are imported only
when chosen, so ``--help`` stays quick and scikit-learn loads only when needed.

Every verb shares ``--logs`` and ``--json`` (one parent parser, ``COMMON``);
a bad argument is one line on stderr and exit 2; a closed pipe (``| head``)
ends the verb quietly.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

# verb -> module under analysis.verbs, in the order --help lists them
VERBS = {
    "summary": "summary",
    "import-cloth-reskin": "import_cloth_reskin",
    "train": "train",
    "cv": "cv",
    "train-image": "train_image",
    "eval-image": "eval_image",
    "tables": "tables",
    "plot": "plot",
    "verify": "verify",
}

_HELP = {
    "summary": "what a log folder holds: sessions, episodes, trials, problems",
    "import-cloth-reskin": "convert the original lab's published dataset into session logs",
    "train": "train a tactile classifier from the logs into models/",
    "cv": "episode-grouped cross-validation: confusion matrix, balanced accuracy",
    "train-image": "train the image classifier (ResNet-18) on the episodes' camera frames into models/",
    "eval-image": "an image model's confusion matrix and balanced accuracy on the logs' episodes",
    "tables": "the paper's Tables II/III from trial records, with intervals and tests",
    "plot": "terminal plots of episodes, confusion matrices and success rates",
    "verify": "check the sealed allocations: commitments, attempts and the seeded schedule",
}


class Parser(argparse.ArgumentParser):
    """argparse, with a bad argument reported in one line (the usage is one ``--help`` away)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see --help)\n")


def _number(kind, low=None, high=None, low_open=False, high_open=False):
    """An argparse ``type``: a number of ``kind`` within [low, high] (or open ends), else a one-line reason."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                             f"got {text!r}") from None
        if value != value or (low is not None and (value < low or low_open and value == low)) or \
                (high is not None and (value > high or high_open and value == high)):
            lo = "" if low is None else f"{'>' if low_open else '>='} {low}"
            hi = "" if high is None else f"{'<' if high_open else '<='} {high}"
            raise argparse.ArgumentTypeError(f"must be {' and '.join(x for x in (lo, hi) if x)}, got {text}")
        return value
    parse.__name__ = kind.__name__        # argparse names the type in its messages
    return parse


positive_int = _number(int, 1)
non_negative_int = _number(int, 0)
fraction_open = _number(float, 0.0, 1.0, low_open=True, high_open=True)     # (0, 1)
fraction_up_to_one = _number(float, 0.0, 1.0, low_open=True)               # (0, 1]


def out_file(text: str) -> Path:
    """An argparse ``type`` for a file to write: its folder must exist (nothing is created behind a typo)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder; give a file name")
    if not path.parent.is_dir():
        raise argparse.ArgumentTypeError(f"folder {path.parent} does not exist")
    return path


#: --logs and --json, shared by every verb (``parents=[COMMON]``).
COMMON = Parser(add_help=False)
COMMON.add_argument("--logs", type=Path, default=Path("logs"), metavar="DIR",
                    help="log folder to read (default: logs/)")
COMMON.add_argument("--json", action="store_true", help="print JSON instead of text")


def build_parser(prog: str = "singulate analysis", chosen: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the ``chosen`` verb's module is imported for its arguments."""
    parser = Parser(prog=prog, description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for verb, module in VERBS.items():
        p = sub.add_parser(verb, help=_HELP[verb], description=_HELP[verb], parents=[COMMON])
        p.set_defaults(_module=module)
        mod = _load(module) if verb == chosen else None
        if mod is not None:
            mod.add_arguments(p)
    return parser


def _load(module: str):
    try:
        return importlib.import_module(f"analysis.verbs.{module}")
    except ModuleNotFoundError as exc:
        if exc.name == f"analysis.verbs.{module}":
            return None
        raise


#: Third-party packages the analysis verbs need, and the extra that installs them.
EXTRA_OF = {"sklearn": "analysis", "scipy": "analysis", "skops": "analysis", "numba": "analysis",
             "matplotlib": "analysis", "plotext": "analysis", "threadpoolctl": "analysis",
             "torch": "image", "torchvision": "image", "safetensors": "image"}


def missing_extra(module: str) -> str:
    """The one line a verb prints when a package of an extra is not installed."""
    top = module.split(".")[0]
    return (f"singulate analysis: needs {top}, which this install lacks: "
            f"pip install -e '.[{EXTRA_OF.get(top, 'analysis')}]'")


def _quiet_stdout() -> None:
    """After a closed pipe: point stdout at /dev/null, so the interpreter's last flush is quiet too."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    try:
        return _main(argv, chosen)
    except ModuleNotFoundError as exc:      # a base install without the analysis extra
        if exc.name and exc.name.split(".")[0] in EXTRA_OF:
            print(missing_extra(exc.name), file=sys.stderr)
            return 2
        raise


def _main(argv: list[str], chosen: str | None) -> int:
    parser = build_parser(chosen=chosen)
    args = parser.parse_args(argv)
    mod = _load(args._module)
    if mod is None:
        print(f"singulate analysis {args.verb}: not available in this build", file=sys.stderr)
        return 2
    try:
        code = int(mod.run(args) or 0)
        sys.stdout.flush()
        return code
    except KeyboardInterrupt:
        print(f"singulate analysis {args.verb}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `... | head` is fine
        _quiet_stdout()
        return 0


if __name__ == "__main__":
    sys.exit(main())
