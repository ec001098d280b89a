"""``singulate analysis VERB``: logs -> datasets -> classifiers -> tables and plots.

Each verb lives in ``analysis/verbs/<module>.py`` with ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; they are imported only
when chosen, so ``--help`` stays quick and torch/sklearn load only when needed.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

# verb -> module under analysis.verbs, in the order --help lists them
VERBS = {
    "summary": "summary",
    "import-cloth-reskin": "import_cloth_reskin",
    "train": "train",
    "cv": "cv",
    "tables": "tables",
    "plot": "plot",
}

_HELP = {
    "summary": "what a log folder holds: sessions, episodes, trials, problems",
    "import-cloth-reskin": "convert the original lab's published dataset into session logs",
    "train": "train a tactile classifier from the logs into models/",
    "cv": "episode-grouped cross-validation: confusion matrix, balanced accuracy",
    "tables": "the paper's Tables II/III from trial records, with intervals and tests",
    "plot": "terminal plots of episodes, confusion matrices and success rates",
}


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--logs", type=Path, default=Path("logs"), metavar="DIR",
                   help="log folder to read (default: logs/)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")


def build_parser(prog: str = "singulate analysis", chosen: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the ``chosen`` verb's module is imported for its arguments."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for verb, module in VERBS.items():
        p = sub.add_parser(verb, help=_HELP[verb], description=_HELP[verb])
        p.set_defaults(_module=module)
        add_common(p)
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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(chosen=chosen)
    args = parser.parse_args(argv)
    mod = _load(args._module)
    if mod is None:
        print(f"singulate analysis {args.verb}: not available in this build", file=sys.stderr)
        return 2
    try:
        return int(mod.run(args) or 0)
    except KeyboardInterrupt:
        print(f"singulate analysis {args.verb}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `... | head` is fine
        return 0


if __name__ == "__main__":
    sys.exit(main())
