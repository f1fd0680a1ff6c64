"""The ``pbsm`` command: regenerate the C code and reproduce the paper's figures headless."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str):  # noqa: D401
        self.exit(2, f"pbsm: error: {message}\n")


def _codegen(args) -> int:
    from pbsm import codegen

    written = codegen.generate(args.out, force=args.force)
    print(f"wrote {len(written)} files to {written[0].parent}")
    return 0


def _reproduce(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from pbsm import params, plots

    man, exp = params.load_manipulator(), params.load_experiments()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, make in tqdm(plots.MODEL_FIGURES.items(), desc="figures", unit="fig"):
        fig = make(man, exp)
        fig.savefig(out / f"{name}.png", dpi=120)
        plt.close(fig)
    print(f"wrote {len(plots.MODEL_FIGURES)} figures to {out}")
    return 0


def _parser() -> _Parser:
    parser = _Parser(prog="pbsm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("codegen", help="regenerate the C sources and headers")
    p.add_argument("--out", type=Path, default=None, help="output folder (default models/generated)")
    p.add_argument("--force", action="store_true", help="write into a folder that holds other files")
    p.set_defaults(func=_codegen)
    p = sub.add_parser("reproduce", help="write the paper's figures")
    p.add_argument("--out", default="results", help="output folder (default results)")
    p.set_defaults(func=_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pbsm`` console script."""
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileExistsError) as err:
        print(f"pbsm: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
