"""What the subcommands share: argument types that say what they expected, and a parser that
raises instead of exiting (so that every rank reports through one path)."""

from __future__ import annotations

import argparse

from ..errors import ConfigError


def positive_int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def number_list(text: str) -> tuple[float, ...]:
    return tuple(number(part) for part in text.split(",") if part.strip())


def int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 7,18, got {text!r}") from None


def memory(text: str) -> float:
    from ..planning.plan import parse_memory

    try:
        return parse_memory(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def triple(text: str) -> tuple[float, float, float]:
    values = number_list(text)
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z, got {text!r}")
    return values


def grid(text: str) -> tuple[int, int]:
    from ..geometry.grid import parse_grid

    try:
        return parse_grid(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class Parser(argparse.ArgumentParser):
    """argparse that raises instead of exiting, so every rank reports through one path."""

    def error(self, message):
        # print_error says "mpirecon: error:" once; the subcommand's name stays ("mpirecon
        # reconstruct: ..." becomes "reconstruct: ...")
        prog = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        raise ConfigError(f"{prog}: {message}" if prog else message)



def word_list(text: str) -> tuple[str, ...]:
    return tuple(w.strip() for w in text.split(",") if w.strip())


def add_frame_flags(group) -> None:
    """--origin and --float32: the frame of the output mesh's vertices (output/frame.py)."""
    group.add_argument("--origin", type=origin, default=None, metavar="auto|none|X,Y,Z",
                       help="subtract this point from the output's vertices and record it in "
                            "the file (auto: the extent's middle, rounded; default: auto for "
                            ".glb and .obj, none for .ply)")
    group.add_argument("--float32", action="store_true",
                       help=".ply: single-precision vertices less the origin (auto unless "
                            "given), for viewers; .glb is always float32")


def origin(text: str):
    from ..errors import ConfigError
    from ..output.frame import parse_origin

    try:
        return parse_origin(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
