"""``facespace template make``: a template of any registered topology from a mesh."""
from __future__ import annotations

import argparse

from ..data.template import Template
from ._common import console


def add_parser(sub) -> None:
    p = sub.add_parser("template", help="templates of any registered topology")
    s = p.add_subparsers(dest="template_command", required=True, metavar="ACTION")
    m = s.add_parser("make", help="a template from a registered face mesh",
                     description="Build a template (topology, boundary loops, landmarks, UVs, "
                     "regions) from a registered face mesh, for databases in another topology "
                     "than the embedded kit's.")
    m.add_argument("mesh", help="an open triangle mesh in mm (+z out of the face, +y up)")
    m.add_argument("--out", required=True, help="template file (.npz)")
    m.add_argument("--landmarks", help="'name index' lines, or coordinates in any landmark "
                   "format (snapped to the nearest vertices)")
    m.add_argument("--uv", help="texture coordinates, one 'u v' line per vertex (default: a "
                   "fold-free chart with the outer loop on a rectangle)")
    m.add_argument("--outer-boundary", help="ordered outer-loop vertex indices (the author's "
                   "OuterBoundaryIndices.txt)")
    m.add_argument("--mouth-boundary", help="ordered mouth-loop vertex indices (the author's "
                   "InnerBoundaryIndices.txt)")
    m.add_argument("--mouth-loop", type=int, help="which inner boundary loop is the mouth "
                   "(0 = the longest), where no mouth landmarks say it")
    m.set_defaults(func=run_make)


def run_make(a: argparse.Namespace) -> int:
    t = Template.from_mesh(a.mesh, a.landmarks, a.uv, outer_boundary=a.outer_boundary,
                           mouth_boundary=a.mouth_boundary, mouth_loop=a.mouth_loop)
    t.save(a.out)
    loops = ", ".join(f"{k} {len(v)}" for k, v in t.boundary_loops.items())
    console.print(f"wrote {a.out}: {t.n_vertices} vertices, {len(t.triangles)} triangles, "
                  f"{len(t.landmarks)} landmarks, loops: {loops}")
    return 0
