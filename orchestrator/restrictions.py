"""The link restrictions and γ options that ``design``, ``compare`` and ``tradeoff`` share, and the
one parser of link lists (``0-5,2-7`` on the command line, one ``I-J`` or ``I J`` a line in a
candidate-link file)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rigidswarm.designer.problem import DEFAULT_GAMMA, DEFAULT_GAMMA_FRACTION, GAMMA_AUTO
from rigidswarm.orchestrator.errors import UserError
from rigidswarm.wire.edges import Edge


def parse_links(text: str | None, flag: str) -> tuple[Edge, ...]:
    """``"0-5,2-7"`` → ((0, 5), (2, 7)) as written (the designer normalises and checks ids)."""
    if not text:
        return ()
    out = []
    lines = (line.split("#")[0] for line in text.splitlines())
    for part in ",".join(lines).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            i, j = (int(v) for v in part.replace("-", " ").split())
        except ValueError:
            raise UserError(f"{flag} {part!r}: give links as I-J pairs, e.g. 0-5,2-7") from None
        out.append((i, j))
    return tuple(out)


def read_link_file(path: Path, flag: str = "--candidates") -> tuple[Edge, ...]:
    """A candidate-link file: one link a line (``I-J`` or ``I J``; ``#`` starts a comment)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot read it ({exc.strerror})") from None
    links = parse_links(text, f"{flag} {path}:")
    if not links:
        raise UserError(f"{flag} {path}: no links in it; write one link a line, e.g. 0-5")
    return links


def gamma_value(text: str) -> float | str:
    """``--gamma``: a positive number or ``auto``."""
    if text == GAMMA_AUTO:
        return GAMMA_AUTO
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give a number (e.g. 0.05) or auto") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: gamma must be > 0 (or auto)")
    return value


def add_restriction_arguments(p: argparse.ArgumentParser, gamma_flag: str = "--gamma") -> None:
    """--max-range, --forbid, --require, --candidates, ``gamma_flag`` and --gamma-fraction."""
    g = p.add_argument_group("restricted links (radio range; see docs/radio-range.md)")
    g.add_argument("--max-range", type=float, default=None, metavar="R",
                   help="longest allowed link")
    g.add_argument("--forbid", default=None, metavar="LINKS",
                   help="forbidden links, e.g. 0-1,4-5")
    g.add_argument("--require", default=None, metavar="LINKS", help="required links, e.g. 0-5")
    g.add_argument("--candidates", type=Path, default=None, metavar="FILE",
                   help="allowed links: a file with one link a line (I-J)")
    g.add_argument(gamma_flag, dest="gamma", type=gamma_value, default=None,
                   help=f"lower bound on the nonzero eigenvalues, or auto: the given fraction of "
                   f"gamma_max, the largest any valid stress on the allowed links reaches "
                   f"(default: auto with restrictions, else {DEFAULT_GAMMA:g})")
    g.add_argument("--gamma-fraction", type=float, default=DEFAULT_GAMMA_FRACTION, metavar="F",
                   help="with gamma auto: gamma = F * gamma_max (default %(default)g)")


def restrictions_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The restriction keywords of `designer.candidates.design_restricted` ({} when none)."""
    out: dict[str, Any] = {}
    if args.max_range is not None:
        if not args.max_range > 0:
            raise UserError(f"--max-range {args.max_range:g}: give a positive distance")
        out["max_range"] = args.max_range
    if args.forbid:
        out["forbidden"] = parse_links(args.forbid, "--forbid")
    if args.require:
        out["required"] = parse_links(args.require, "--require")
    if args.candidates is not None:
        out["candidates"] = read_link_file(args.candidates)
    return out


def gamma_from_args(args: argparse.Namespace, restricted: bool) -> float | str:
    """--gamma as given; unset: auto for restricted links, else the default γ."""
    if args.gamma is not None:
        return args.gamma
    return GAMMA_AUTO if restricted else DEFAULT_GAMMA
