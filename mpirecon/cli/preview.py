"""``mpirecon preview``: a shaded picture of a mesh, decimated to render in seconds."""

from __future__ import annotations

from .args import number, positive_int


def add_parser(sub, common) -> None:
    """The ``preview`` subcommand and its flags."""
    pre = sub.add_parser("preview", parents=[common],
                         help="a shaded picture of a mesh (decimated to render in seconds)")
    pre.add_argument("mesh", help="mesh (.ply or .h5)")
    pre.add_argument("-o", "--output", required=True, help="picture to write (.png)")
    pre.add_argument("--azimuth", type=number, default=-60.0, help="degrees (default -60)")
    pre.add_argument("--elevation", type=number, default=45.0, help="degrees (default 45)")
    pre.add_argument("--max-triangles", type=positive_int, default=150_000,
                     help="decimate to about this many triangles (default 150000)")


def run(args) -> None:
    from ..output.pictures import preview

    shown = preview(args.mesh, args.output, args.azimuth, args.elevation, args.max_triangles)
    print(f"wrote {args.output}: {shown['shown']} of {shown['triangles']} triangles shown")
