"""Tables of ``eval_default_models.sh`` folders (``spdpose.evaluation.summary``): mAP per run
with the mean of the six columns, and the median errors per category.

    .venv/bin/python benchmarks/summarize_eval.py OUT_DIR [OUT_DIR ...] [--no-errors]

Prints Markdown.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spdpose.errors import InputError
from spdpose.evaluation.summary import summary_tables


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--no-errors", action="store_true", help="only the mAP table")
    args = parser.parse_args(argv)
    try:
        print(summary_tables(args.folders, errors=not args.no_errors))
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
